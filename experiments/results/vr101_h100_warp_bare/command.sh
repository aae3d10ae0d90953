#!/bin/bash
# The runs of this folder (session 38, 2026-12-22 12:11-12:24, device tool, one NVIDIA H100 80GB HBM3
# with 16 host cores, mujoco 4.0.1 / mujoco-mjx 3.17.0 / warp-lang 1.18.0, jax 0.11.2).
# First call on a freshly started machine (installs the wheels, stashes warp-lang's first part):
#   carry [".whl", ".wp/a"]:  TRAIN_LIMIT=0 PROJECTOR_LIMIT=0 RENDER_LIMIT=0 bash benchmarks/gpu_warp.sh first
# 1. overlap_on_failure.log: the paper-scale recipe with Warp labels and the shape network trained
#    beside the labelling (carry [".wp/b"]):
#      LABEL_BACKEND=warp bash benchmarks/gpu_vr101.sh --overlap on --set plan.backend="mujoco"
#    -> train_shape failed at its first step: "CUDA_ERROR_STREAM_CAPTURE_UNSUPPORTED: operation not
#       permitted when stream is capturing [executable_name='jit_step']", then the label stage
#       failed in MuJoCo Warp's broadphase launch (113 s into both). Since then the pipeline refuses
#       --overlap on with Warp labels on a GPU (Pipeline._refuse_overlap_with_warp).
# 2. call.log: the same recipe from nothing on that machine, without overlap; everything the first
#    try had left removed, the CUDA driver's JIT cache (~/.nv) included, so that Warp compiled and
#    the driver JIT-compiled every kernel as on a bare machine (only the wheel installs of the first
#    call are not in this command's time):
rm -rf runs/vr101 ~/.cache/warp ~/.cache/jax ~/.nv   # what BARE=1 bash benchmarks/gpu_vr101.sh now does first
LIMIT=570 LABEL_BACKEND=warp bash benchmarks/gpu_vr101.sh --set 'plan.backend="mujoco"'   # carry [".wp/b"]
#    -> the device tool's 600 s limit ended it in the plan stage, after 3 of its 4 planners; no report.
