# The run whose report is in this folder (session 13, while no GPU machine started): the paper-scale
# recipe's data on a 2-core CPU, with the image size, network widths, evaluation views, planning and
# training time cut as the report's "Changed from the recipe file" table lists; the default model
# (the gripper drawn into the pre-grasp image). ../vr101_cpu_static_scene is the session-9 run of the
# same command with the static scene as input.
cd "$(dirname "$0")/../../.."  # the repository root
dggn reproduce --recipe data_gen/vr_grasping_101.toml --workdir runs/vr101_cpu --no-progress \
  --set render.image_size=64 --set model.image_size=64 --set model.identity_dim=128 \
  --set 'model.shape_widths=[16, 32, 64, 64]' --set 'model.decoder_widths=[32, 16, 8]' \
  --set 'model.state_widths=[16, 32, 64, 64]' --set model.state_dim=128 \
  --set 'model.local_widths=[16, 32, 64]' --set model.local_dim=64 --set model.hidden_dim=128 \
  --set model.num_samples=48 \
  --set 'label.job.backend="mujoco"' --set 'eval_label.job.backend="mujoco"' \
  --set eval_label.job.num_seeds=3 \
  --set shape.time_budget_s=900 --set outcome.time_budget_s=600 --set baseline.time_budget_s=300 \
  --set evaluate.azimuths=2 --set plan.repeats=2 --set plan.max_steps=10 --set plan.max_seeds_per_scene=1 \
  --set plan.cem_population=16 --set plan.cem_elites=4
