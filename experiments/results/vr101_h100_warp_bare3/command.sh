#!/bin/bash
# The run of this folder (session 42, 2026-12-24 11:22-11:31 UTC, code of 0fed45e, device tool, one
# NVIDIA H100 80GB HBM3 with 16 host cores, mujoco 4.0.1 / mujoco-mjx 3.17.0 / warp-lang 1.18.0,
# jax 0.11.2). A pair of calls to one freshly started machine (warp-lang's 149 MB wheel is over one
# call's 64 MiB, so it travels in two parts: benchmarks/device_warp.sh, packed by pack_warp.sh).
# Call 1, the machine's first (2.6 s wall: installs the wheels, stashes warp-lang's first part):
#   carry [".whl", ".wp/a"]:
TRAIN_LIMIT=0 PROJECTOR_LIMIT=0 RENDER_LIMIT=0 bash benchmarks/gpu_warp.sh first
# Call 2, within the machine's 30 s idle release (515.5 s wall, rc 0): removes the workdir and every
# compile cache (JAX's, Warp's kernels, the CUDA driver's JIT cache), unpacks warp-lang, then
# `dggn reproduce` of data_gen/vr_grasping_101.toml with the one-call budgets of gpu_vr101.sh,
# labels on MJX-Warp and the planners' poses checked by C MuJoCo on the 16 host cores. The loop
# copies stages.json out as it grows (a live copy, in case the call were cut). call.log is the
# output without progress bars or blank lines.
#   carry [".wp/b"]:
(while sleep 5; do cp runs/vr101/stages.json $OUT/stages_live.json 2>/dev/null; done) &
BARE=1 LIMIT=565 LABEL_BACKEND=warp bash benchmarks/gpu_vr101.sh --set 'plan.backend="mujoco"'
# Files: report.md and its figures, stages.json, results (evaluation.json, planning.json), the
# resolved recipe (recipe.json) and the training logs (train/) from $OUT/vr101.tgz.
# repeat_cut/: the same pair on another freshly started H100 machine 27 min later (host CPU
# family 6 model 143, against model 207 above). Call 1 5.2 s; call 2 with the 563 s this
# session's device time still allowed (so LIMIT 530), output filtered; the device tool ended it
# in the plan stage. repeat_cut/stages.json is the live copy, call.log the output as above.
#   BARE=1 LIMIT=530 REPORT_LIMIT=20 LABEL_BACKEND=warp bash benchmarks/gpu_vr101.sh \
#     --set 'plan.backend="mujoco"' 2>&1 | grep -v "load on device" | tail -40
