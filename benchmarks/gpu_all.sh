#!/bin/bash
# The GPU figures the open issues ask for, in one device call of under 9.5 minutes: training
# throughput (#5), where an MJX step's time goes (#4), rendering (#3), labelling rate vs C MuJoCo
# and agreement (#4). Needs the mujoco / mujoco-mjx / trimesh wheels in .whl/ (see the device
# README); writes JSON under $OUT. Each part's limit (seconds) is an environment variable; 0 skips
# it: TRAIN_LIMIT (100), PROFILE_LIMIT (200, variants in PROFILE_VARIANTS), RENDER_LIMIT (50),
# C_LIMIT (60: the C MuJoCo labeller alone on all cores, bench_c_labeller.py), LABEL_LIMIT (180),
# DATA_LIMIT (0: the paper-scale recipe's data factory, stages objects, render,
# label and eval_label with C MuJoCo labels on all cores, for #7's stage table; its stages.json
# comes back as $OUT/vr101_data_stages.json); TRAIN_ARGS are passed to bench_train.py;
# PREGRASP_LIMIT (0) times the outcome stages again without the gripper drawn into the images
# (model.pregrasp="scene", $OUT/train_gpu_scene.json) against TRAIN_LIMIT's default-model steps.
# Usage (device tool, carry .whl): bash benchmarks/gpu_all.sh
# Short call when device time is scarce (~5 min): TRAIN_LIMIT=100 PROFILE_LIMIT=0 RENDER_LIMIT=0 \
#   LABEL_LIMIT=0 DATA_LIMIT=170 bash benchmarks/gpu_all.sh
. benchmarks/device_env.sh
part() { local limit=$1; shift; [ "$limit" = 0 ] && return; timeout -k 5 $limit "$@" 2>&1 | grep -v warp | tail -25; date +%T; }
part ${TRAIN_LIMIT:-100} python benchmarks/bench_train.py --mode gpu --time-budget $(( ${TRAIN_LIMIT:-100} - 40 )) ${TRAIN_ARGS} --out $OUT/train_gpu.json
part ${PREGRASP_LIMIT:-0} python benchmarks/bench_train.py --mode gpu --time-budget $(( ${PREGRASP_LIMIT:-0} - 40 )) \
  --pregrasp scene --stages dggn,baseline --batches 256 --no-pipeline --out $OUT/train_gpu_scene.json
part ${PROFILE_LIMIT:-200} python benchmarks/profile_mjx_step.py --object cup_000 --batch 8192 --steps 50 \
  --variants ${PROFILE_VARIANTS:-label iter1 nocontact} --out $OUT/profile_step_gpu.json
part ${RENDER_LIMIT:-50} python benchmarks/bench_render.py --backend mjx --sections 32 128 --scenes 8 --workers 16 --out $OUT/render_gpu.json
part ${C_LIMIT:-60} python benchmarks/bench_c_labeller.py --out $OUT/c_labeller_gpu_host.json
part ${LABEL_LIMIT:-180} python benchmarks/bench_label.py --batch 8192 --repeats 2 --agree 400 --time-budget $(( ${LABEL_LIMIT:-180} - 90 )) --out $OUT
part ${DATA_LIMIT:-0} python -m dggn_jax.cli reproduce --recipe data_gen/vr_grasping_101.toml --workdir runs/vr101 \
  --stages objects render label eval_label --set 'label.job.backend="mujoco"' \
  --set 'eval_label.job.backend="mujoco"' --no-progress
if [ "${DATA_LIMIT:-0}" != 0 ] && [ -f runs/vr101/stages.json ]; then
  cp runs/vr101/stages.json $OUT/vr101_data_stages.json && cat runs/vr101/stages.json
fi
