"""The paper's pre-grasp image (gripper drawn in) or the static scene plus the action? (issue 5)

The outcome networks' state encoders see the static scene's RGBD with the open gripper drawn in at
its pose (``model.pregrasp="gripper"``, the paper's pre-grasp image and the default; drawn by
``dggn_jax.pregrasp``, exact, inside the jitted network) or the static scene alone, the grasp
entering only as the 6-DOF action vector (``"scene"``, the default before). This takes a finished
workdir made with either, copies its data and its pre-trained shape network (which sees the
static scene either way) into a second workdir, trains both outcome networks there again with the
other input (same steps, rate and seed) and evaluates them on the same balanced test sets (run it
again to resume):

    python experiments/pregrasp.py --workdir runs/quickstart [--recipe quickstart]
        [--baseline-seeds 1 2] [--out experiments/results/pregrasp_quickstart.json]

Reported: outcome accuracy per elevation (all categories) of DGGN and the baseline with each
input, the differences, and the binomial standard error of one cell. ``--baseline-seeds`` also
retrains the baseline with other training seeds (initialisation and batches) with each input, in
workdirs of their own, to tell an effect of the input from one of the seed. Wall times of the
training stages are listed but were measured at whatever load the machine had; the cost of
drawing the gripper is measured by ``benchmarks/bench_train.py --pregrasp gripper``.
"""

from __future__ import annotations

import json
import platform
from pathlib import Path

from dggn_jax import layout
from dggn_jax.evaluate import se_points
from joint_finetune import (accuracy, compare_accuracy, copy_parts, eval_grasps, finished_workdir, model_setting,
                            rerun, trained_model, write_result)

# What the copy takes from the finished workdir: data, renders, labels and the shape network
# (keyed by the fields it is built by, so the gripper run uses it as it is).
_SHARED = (*layout.DATA_ENTRIES, layout.run_entry("dggn", "shape"))
_MODELS = ("dggn", "baseline")


def _stage_seconds(workdir: Path, models=_MODELS) -> dict:
  """Wall time of the longest completed call of each outcome training stage (the one that trained;
  later calls only found the finished checkpoint)."""
  stages = json.loads(layout.stages_file(workdir).read_text())
  out = {}
  for m in models:
    rec = stages[f"train_{m}"]
    calls = [c["seconds"] for c in rec.get("calls", [rec]) if c.get("completed", True)]
    out[m] = max(calls) if calls else None
  return out


def _baseline_seed(args, scene: Path, gripper: Path, seed: int, frame: str) -> dict:
  """The baseline retrained with training seed ``seed`` on each input: accuracy per elevation."""
  out = {}
  for kind, src in (("scene", scene), ("gripper", gripper)):
    w = src.with_name(f"{src.name}_baseline_seed{seed}")
    copy_parts(src, w, (*_SHARED, layout.run_entry("dggn", "outcome")))  # DGGN as it is: only the baseline trains
    rerun(args.recipe, w, ["train_baseline", "evaluate"], model_setting("pregrasp", kind), f"baseline.seed={seed}", frame)
    out[kind] = accuracy(w, "baseline")
  return out


def main(argv=None) -> int:
  args, given_dir = finished_workdir(argv, __doc__, lambda ap: ap.add_argument(
      "--baseline-seeds", type=int, nargs="*", default=[], help="more training seeds for the baseline"))
  trained = trained_model(given_dir)  # what its outcome networks were trained with
  given = trained.pregrasp
  frame = model_setting("action_frame", trained.action_frame)  # kept as it was
  other = "scene" if given == "gripper" else "gripper"
  other_dir = given_dir.with_name(f"{given_dir.name}_{other}")  # an existing one resumes
  copy_parts(given_dir, other_dir, _SHARED)
  wall = rerun(args.recipe, other_dir, ["train_dggn", "train_baseline", "evaluate"], model_setting("pregrasp", other),
               frame)
  scene, gripper = (given_dir, other_dir) if given == "scene" else (other_dir, given_dir)
  n = eval_grasps(scene)
  acc, diff = compare_accuracy({"scene": scene, "gripper": gripper}, _MODELS)
  result = {
      "experiment": "static scene + action vs the pre-grasp image (gripper drawn in) in both outcome networks",
      "recipe": args.recipe, "scene_workdir": str(scene), "gripper_workdir": str(gripper),
      "eval_grasps": n, "se_points_at_50pct": se_points(n), "accuracy": acc, "gripper_minus_scene": diff,
      "baseline_other_seeds": {str(sd): _baseline_seed(args, scene, gripper, sd, frame) for sd in args.baseline_seeds},
      "train_s": {"scene": _stage_seconds(scene), "gripper": _stage_seconds(gripper)},
      "wall_s_this_call": round(wall, 1), "python": platform.python_version(),
  }
  write_result(result, Path(args.out or f"experiments/results/pregrasp_{args.recipe}.json"))
  return 0


if __name__ == "__main__":
  raise SystemExit(main())
