"""World-frame or camera-frame actions for the outcome networks? (issue 5)

Both outcome networks see the scene's RGBD (with or without the gripper drawn in, as the given
workdir was trained; ``model.pregrasp``) plus the 6-DOF action. By default the action is the grasp
pose in the world frame, so to judge it a network must relate world coordinates to where the
object is in an image taken from a view it is also told; ``model.action_frame="camera"`` gives it
the pose in that view's camera frame instead. This takes a finished workdir (any recipe), copies
its data and its pre-trained shape network into a second workdir, trains both outcome networks
there again with camera-frame actions (same steps, rate and seed) and evaluates them on the same
balanced test sets (run it again to resume):

    python experiments/action_frame.py --workdir runs/quickstart [--recipe quickstart]
        [--out experiments/results/action_frame_quickstart.json]

Reported: outcome accuracy per elevation (all categories) of DGGN and the baseline with world-
and with camera-frame actions, the differences, and the binomial standard error of one cell.
"""

from __future__ import annotations

import platform
from pathlib import Path

from dggn_jax import layout
from dggn_jax.evaluate import se_points
from joint_finetune import (compare_accuracy, copy_parts, eval_grasps, finished_workdir, model_setting, rerun,
                            trained_model, write_result)

# What the copy takes from the finished workdir: data, renders, labels and the shape network
# (keyed by the fields it is built by, so a camera-frame run can use it as it is).
_SHARED = (*layout.DATA_ENTRIES, layout.run_entry("dggn", "shape"))


def main(argv=None) -> int:
  args, world = finished_workdir(argv, __doc__)
  trained = trained_model(world)
  if trained.action_frame != "world":
    raise SystemExit(f"{world} was trained with camera-frame actions already; give a world-frame workdir")
  camera = world.with_name(world.name + "_camera")  # an existing one resumes
  copy_parts(world, camera, _SHARED)
  wall = rerun(args.recipe, camera, ["train_dggn", "train_baseline", "evaluate"], model_setting("action_frame", "camera"),
               model_setting("pregrasp", trained.pregrasp))  # the same image input as there
  n = eval_grasps(world)
  acc, diff = compare_accuracy({"world": world, "camera": camera})
  result = {
      "experiment": "world- vs camera-frame action features in both outcome networks",
      "recipe": args.recipe, "world_workdir": str(world), "camera_workdir": str(camera),
      "eval_grasps": n, "se_points_at_50pct": se_points(n), "accuracy": acc, "camera_minus_world": diff,
      "wall_s": round(wall, 1), "python": platform.python_version(),
  }
  write_result(result, Path(args.out or f"experiments/results/action_frame_{args.recipe}.json"))
  return 0


if __name__ == "__main__":
  raise SystemExit(main())
