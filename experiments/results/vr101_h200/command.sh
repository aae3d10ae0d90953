# The run whose report is in this folder (session 33, 2026-12-21 19:04-19:26): the paper-scale recipe
# (data_gen/vr_grasping_101.toml) through the device tool, which gave an NVIDIA H200 (not an H100)
# with 16 host cores. Three calls on the same warm machine and workdir (call1.log .. call3.log):
#   1. 527 s: objects, render, label, eval_label, the three training stages (each to its time
#      budget), then evaluate was cut by LIMIT=480 while compiling;
#   2. 474 s: the training stages, resumed because the first call's budgets had cut them
#      ("out_of_time"), trained on for another budget each (shape 2,400 -> 6,100 steps, DGGN
#      200 -> 1,900, baseline 1,100 -> 4,600), then evaluate; plan was cut by the limit;
#   3. 299 s: plan and report alone.
# Cut from the recipe (the report's "Changed from the recipe file" table): C MuJoCo labelling on the
# 16 cores instead of MJX, training by wall-clock budget (twice each: 200/100/70 s in all instead of
# 25,000/12,500/12,500 steps), 2 azimuths per elevation instead of 8, 4 planning repeats instead of 8.
cd "$(dirname "$0")/../../.."  # the repository root
ARGS=(--set 'label.job.backend="mujoco"' --set 'eval_label.job.backend="mujoco"'
      --set shape.time_budget_s=100 --set outcome.time_budget_s=50 --set baseline.time_budget_s=35
      --set evaluate.azimuths=2 --set plan.repeats=4)
LIMIT=480 REPORT_LIMIT=40 bash benchmarks/gpu_vr101.sh "${ARGS[@]}"                # call 1
LIMIT=420 REPORT_LIMIT=40 bash benchmarks/gpu_vr101.sh "${ARGS[@]}"                # call 2
LIMIT=470 REPORT_LIMIT=40 bash benchmarks/gpu_vr101.sh --stages plan report "${ARGS[@]}"  # call 3
