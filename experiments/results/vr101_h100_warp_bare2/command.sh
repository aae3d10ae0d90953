#!/bin/bash
# The runs of this folder (session 39, 2026-12-22, device tool, one NVIDIA H100 80GB HBM3 with 16
# host cores, mujoco 4.0.1 / mujoco-mjx 3.17.0 / warp-lang 1.18.0, jax 0.11.2). Each run is a pair
# of calls to one freshly started machine (warp-lang travels in two parts, benchmarks/device_warp.sh):
#   carry [".whl", ".wp/a"]:  TRAIN_LIMIT=0 PROJECTOR_LIMIT=0 RENDER_LIMIT=0 bash benchmarks/gpu_warp.sh first
# then within 30 s, carry [".wp/b"]:
#   run A (67afcbf), call_ahead_on.log:
BARE=1 LIMIT=585 LABEL_BACKEND=warp bash benchmarks/gpu_vr101.sh --set 'plan.backend="mujoco"'
#   run B (3f07242), call_parallel_kernels.log:
BARE=1 LIMIT=570 LABEL_BACKEND=warp bash benchmarks/gpu_vr101.sh --set 'plan.backend="mujoco"'
#   run C (1a9fc58, four compile threads), call_four_threads_data_stages.log, the data stages only:
BARE=1 LIMIT=200 REPORT_LIMIT=1 LABEL_BACKEND=warp bash benchmarks/gpu_vr101.sh --set 'plan.backend="mujoco"' --stages objects render label
# Runs A and B were ended by the device tool's 600 s limit (the script's own LIMIT, then its report step, which
# had no time left). The logs are the commands' output without progress bars.
# The autotuning comparison, on run B's machine after it (carry [".whl"]):
#   . benchmarks/device_env.sh; for a in default 0; do [ $a = 0 ] && export XLA_FLAGS=--xla_gpu_autotune_level=0;
#   python benchmarks/bench_train.py --mode gpu --stages shape,dggn,baseline --batches 64 --anchor 64 \
#     --dtypes float32 --impls pallas --no-pipeline --steps 20 --time-budget 100 --out $OUT/train_autotune_$a.json; done
