#!/bin/bash
# The four device calls of this run, in order, on one warm machine (NVIDIA H100 80GB HBM3, 16 host
# cores). Call 1 carries [".whl", ".wp/a"], call 2 [".wp/b"]; calls 3 and 4 resume runs/vr101.
TRAIN_LIMIT=0 PROJECTOR_LIMIT=0 RENDER_LIMIT=0 bash benchmarks/gpu_warp.sh first
SETS=(--set 'plan.backend="mujoco"' --set shape.time_budget_s=100 --set outcome.time_budget_s=35
      --set baseline.time_budget_s=30)
LIMIT=565 LABEL_BACKEND=warp bash benchmarks/gpu_vr101.sh "${SETS[@]}" --stages objects render label eval_label
LIMIT=560 LABEL_BACKEND=warp bash benchmarks/gpu_vr101.sh "${SETS[@]}" --stages train_shape train_dggn train_baseline train_oracle
LIMIT=480 REPORT_LIMIT=40 LABEL_BACKEND=warp bash benchmarks/gpu_vr101.sh "${SETS[@]}" --stages evaluate plan report
# gpu_vr101.sh adds: --set model.projector_impl="pallas" --set evaluate.batch=2048
# --set evaluate.azimuths=2 --set plan.repeats=4 (and its own shape/outcome budgets, overridden above).
