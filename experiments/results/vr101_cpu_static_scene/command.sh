# The run whose report is in this folder (session 9): the paper-scale recipe's data on a 2-core CPU,
# cut as the report's "Changed from the recipe file" table lists, with the outcome networks fed the
# static scene (model.pregrasp="scene", the only input then; set here so that the command still
# makes that run now that the default draws the gripper). ../vr101_cpu is the same run with the
# gripper drawn in.
cd "$(dirname "$0")/../../.."  # the repository root
dggn reproduce --recipe data_gen/vr_grasping_101.toml --workdir runs/vr101_cpu_static_scene --no-progress \
  --set render.image_size=64 --set model.image_size=64 --set model.identity_dim=128 \
  --set 'model.shape_widths=[16, 32, 64, 64]' --set 'model.decoder_widths=[32, 16, 8]' \
  --set 'model.state_widths=[16, 32, 64, 64]' --set model.state_dim=128 \
  --set 'model.local_widths=[16, 32, 64]' --set model.local_dim=64 --set model.hidden_dim=128 \
  --set model.num_samples=48 --set 'model.pregrasp="scene"' \
  --set 'label.job.backend="mujoco"' --set 'eval_label.job.backend="mujoco"' \
  --set eval_label.job.num_seeds=3 \
  --set shape.time_budget_s=900 --set outcome.time_budget_s=600 --set baseline.time_budget_s=300 \
  --set evaluate.azimuths=2 --set plan.repeats=2 --set plan.max_steps=10 --set plan.max_seeds_per_scene=1 \
  --set plan.cem_population=16 --set plan.cem_elites=4
