"""Which projector depth trains the shape network best: hard, blend or expected? (issues 2, 3)

``experiments/depth_mode_fit.py`` fits a free 32^3 grid to many views and finds no mode best on
every shape. This asks the question of the shape network itself, as the pipeline trains it: one
workdir's data (objects, renders, labels) is copied into a workdir per depth mode (and training
seed), the shape network is pre-trained there with ``model.depth_mode`` set (the recipe's other
shape settings unchanged) and scored as the evaluate stage scores it (single-view voxel IoU
against the ground truth and foreground depth L1 of its projection, test and training scenes,
``Pipeline.shape_quality``). Run it again to resume (finished trainings are skipped):

    python experiments/shape_depth_mode.py --workdir runs/qs_data [--recipe quickstart]
        [--modes hard blend expected] [--seeds 0 1] [--steps N] [--out experiments/results/shape_depth_mode_quickstart.json]

The data stages (objects to eval_label) run in ``--workdir`` first if they have not. Wall times
are those of the training stage on whatever load the machine had.
"""

from __future__ import annotations

import json
import platform
from pathlib import Path

import numpy as np

from dggn_jax import layout
from dggn_jax.versions import host_line
from joint_finetune import copy_parts, rerun, write_result

_DATA_STAGES = ("objects", "render", "label", "eval_label")
_SHARED = layout.DATA_ENTRIES
MODES = ("hard", "blend", "expected")


def _arguments(argv):
  import argparse
  ap = argparse.ArgumentParser(description=__doc__.split("\n")[0],
                               formatter_class=argparse.RawDescriptionHelpFormatter, epilog=__doc__)
  ap.add_argument("--workdir", required=True, help="workdir holding (or to hold) the data stages' output")
  ap.add_argument("--recipe", default="quickstart", help="the recipe that workdir is made with")
  ap.add_argument("--modes", nargs="+", default=list(MODES), choices=MODES)
  ap.add_argument("--seeds", nargs="+", type=int, default=[0], help="shape training seeds (init and batches)")
  ap.add_argument("--steps", type=int, default=None, help="shape.steps (default: the recipe's)")
  ap.add_argument("--out", default=None, help="default experiments/results/shape_depth_mode_<recipe>.json")
  args = ap.parse_args(argv)
  if args.steps is not None and args.steps < 1:
    ap.error(f"--steps must be >= 1, got {args.steps}")
  return args


def train_and_score(recipe: str, base: Path, mode: str, seed: int, steps: int | None) -> dict:
  from dggn_jax.pipeline import Pipeline
  from dggn_jax.recipe import load_recipe
  dest = base.with_name(f"{base.name}_shape_{mode}_s{seed}" + (f"_{steps}steps" if steps else ""))
  copy_parts(base, dest, _SHARED)
  sets = [f'model.depth_mode="{mode}"', f"shape.seed={seed}"] + ([f"shape.steps={steps}"] if steps else [])
  rerun(recipe, dest, ["train_shape"], *sets)
  shape = Pipeline(load_recipe(recipe, sets), dest, progress=False).shape_quality()
  stage = json.loads(layout.stages_file(dest).read_text())["train_shape"]
  calls = [c["seconds"] for c in stage.get("calls", [{"seconds": stage["seconds"]}])]
  return {"depth_mode": mode, "seed": seed, "workdir": str(dest),
          "test_voxel_iou": round(shape["test"]["voxel_iou"], 4),
          "train_voxel_iou": round(shape["train"]["voxel_iou"], 4),
          "test_depth_l1_mm": round(1000 * shape["test"]["depth_l1_m"], 1),
          "train_depth_l1_mm": round(1000 * shape["train"]["depth_l1_m"], 1),
          "train_shape_s_per_call": [round(c, 1) for c in calls]}


def main(argv=None) -> int:
  args = _arguments(argv)
  base = Path(args.workdir)
  rerun(args.recipe, base, _DATA_STAGES)
  rows = [train_and_score(args.recipe, base, m, s, args.steps) for m in args.modes for s in args.seeds]
  summary = {}
  for m in args.modes:
    mine = [r for r in rows if r["depth_mode"] == m]
    summary[m] = {k: round(float(np.mean([r[k] for r in mine])), 4 if "iou" in k else 1)
                  for k in ("test_voxel_iou", "train_voxel_iou", "test_depth_l1_mm", "train_depth_l1_mm")}
  recipe_json = json.loads(layout.recipe_file(base).read_text())
  result = {"experiment": "shape network pre-training with each projector depth mode",
            "recipe": args.recipe, "shape_steps": args.steps or recipe_json["shape"]["steps"],
            "seeds": args.seeds, "rows": rows, "mean_over_seeds": summary,
            "python": platform.python_version(), "machine": platform.node(), "cpu": host_line()}
  write_result(result, Path(args.out or f"experiments/results/shape_depth_mode_{args.recipe}.json"))
  return 0


if __name__ == "__main__":
  raise SystemExit(main())
