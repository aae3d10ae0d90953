#!/bin/bash
# The run whose report is in this folder (session 37, 2026-12-22 09:31-09:40, device tool, one NVIDIA
# H100 80GB HBM3 with 16 host cores): the paper-scale recipe (data_gen/vr_grasping_101.toml) in ONE
# command of 540 s wall time (the device tool's figure, the Warp unpacking included), with MJX-Warp
# labels (138,300 training and 21,500 balanced evaluation grasps) and the planner's checks on
# MJX-Warp too. The one-call settings of experiments/results/vr101_h200_one_call (C MuJoCo labels,
# same budgets) so the two compare.
#
# Before it, on the same machine (warp-lang travels in two calls, see benchmarks/device_warp.sh):
#   carry [".whl", ".wp/a"]:  TRAIN_LIMIT=0 PROJECTOR_LIMIT=0 RENDER_LIMIT=0 bash benchmarks/gpu_warp.sh first
#   carry [".wp/b"]:          LABEL_BACKEND=warp bash benchmarks/gpu_vr101.sh
#     -> failed in the label stage: "Failed to allocate 25165824 bytes" (MuJoCo Warp): the recipe
#        check had started JAX on the GPU (a planner's jnp constant), preallocating 75 % of the card
#        before the pipeline could turn preallocation off. Fixed after this run (a64f2da); here the
#        variable was exported by hand instead.
#   the same with XLA_PYTHON_CLIENT_PREALLOCATE=false exported, resuming that workdir -> repeat/
#     (same labels, a second training and evaluation: the run-to-run spread of these budgets).
# Then this run, from nothing: the workdir (with its JAX compilation cache) and Warp's kernel cache
# removed. Not removed: the CUDA driver's JIT cache (~/.nv/ComputeCache), which the failed call had
# filled: Warp's 50 kernel loads took 22.3 s here, against 72.0 s for the first 46 on the bare
# machine (MuJoCo Warp's convex collision kernel alone 28.3 s there, 1.2 s here), so on a bare
# machine this command would take about 50 s longer (~590 s; estimated, not measured).
rm -rf runs/vr101 /root/.cache/warp /root/.cache/dggn_jax /root/.cache/jax
export XLA_PYTHON_CLIENT_PREALLOCATE=false
LABEL_BACKEND=warp bash benchmarks/gpu_vr101.sh   # carry [".wp/b"]; call.log is its output
