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
