"""Do more training grasps, or more training steps, raise the outcome networks' accuracy?

The quickstart trains both outcome networks for a few hundred steps on a few thousand labelled
grasps, and scores 53-59 % on its balanced test sets (the paper: 70-77 %). Its labels are smooth
enough to allow much more (``experiments/label_smoothness.py``). Which is short, data or training?
This takes a finished workdir (any recipe) and makes three more beside it, each with the same
objects, renders, balanced test sets and pre-trained shape network (copied), and trains DGGN's
outcome stage and the baseline CNN again (same rate, batch and seed):

* ``<name>_steps``: the same training grasps, ``--steps`` outcome steps for both networks;
* ``<name>_data``: ``--factor`` times the training grasps (``label.job.per_seed`` x factor: the
  same scenes and seed grasps, each perturbed factor times as often; labelled here), the
  recipe's steps;
* ``<name>_data_steps``: both (its labels are copied from ``<name>_data``).

    python experiments/more_data.py --workdir runs/quickstart [--recipe quickstart] [--factor 10]
        [--steps 1000] [--out experiments/results/more_data_quickstart.json]

Run it again to resume. Reported: per workdir the training grasps and their success rate, the
outcome steps, and both networks' accuracy per elevation (all categories), with the binomial
standard error of one cell. About 45 minutes for the quickstart on a 2-core CPU.
"""

from __future__ import annotations

import json
import platform
import time
from pathlib import Path

from dggn_jax import layout
from dggn_jax.evaluate import se_points
from joint_finetune import (accuracy, copy_parts, eval_grasps, finished_workdir, model_setting, rerun,
                            trained_model, write_result)

# Copied from the finished workdir into every variant: everything but the training labels and the
# outcome networks (and recipe.json: each variant's first run writes its own, with its [label]).
_SHARED = (layout.OBJECTS, layout.RENDERS, layout.LABELS_EVAL, layout.SCENES, layout.XLA_CACHE,
           layout.run_entry("dggn", "shape"))
# "label" runs in every variant: on copied shards it only checks them (and counts them in stages.json)
_STAGES = ["label", "train_dggn", "train_baseline", "evaluate"]


def _arguments(ap) -> None:
  ap.add_argument("--factor", type=int, default=10, help="training grasps per seed, times the recipe's")
  ap.add_argument("--steps", type=int, default=1000, help="outcome steps of the *_steps variants")


def training_grasps(workdir: Path) -> dict:
  """The label stage's counts of a finished workdir: grasps and their success rate."""
  info = json.loads(layout.stages_file(workdir).read_text())["label"]
  return {"grasps": info["grasps"], "success_rate": info["success_rate"]}


def main(argv=None) -> int:
  args, base = finished_workdir(argv, __doc__, _arguments)
  if args.factor < 2 or args.steps < 1:
    raise SystemExit(f"--factor must be >= 2 and --steps >= 1, got {args.factor} and {args.steps}")
  recipe = json.loads(layout.recipe_file(base).read_text())
  job, steps = recipe["label"]["job"], recipe["outcome"]["steps"]
  if recipe["baseline"]["steps"] != steps:
    raise SystemExit(f"{base} trained DGGN for {steps} steps and the baseline for "
                     f"{recipe['baseline']['steps']}; this compares one step count for both")
  trained = trained_model(base)
  pinned = (model_setting("pregrasp", trained.pregrasp), model_setting("action_frame", trained.action_frame))
  more = f"label.job.per_seed={job['per_seed'] * args.factor}"
  long = (f"outcome.steps={args.steps}", f"baseline.steps={args.steps}")
  t0 = time.perf_counter()
  variants = {"base": base}
  for suffix, labels_from, sets in (("steps", "base", long), ("data", None, (more,)),
                                    ("data_steps", "data", (more, *long))):
    dest = base.with_name(f"{base.name}_{suffix}")  # an existing one resumes
    copy_parts(base, dest, _SHARED)
    if labels_from is not None:
      copy_parts(variants[labels_from], dest, (layout.LABELS,))
    rerun(args.recipe, dest, _STAGES, *pinned, *sets)
    variants[suffix] = dest
  n = eval_grasps(base)
  result = {
      "experiment": "more training grasps and/or more outcome steps, same test sets and shape network",
      "recipe": args.recipe, "factor": args.factor, "eval_grasps": n,
      "se_points_at_60pct": se_points(n, 0.6),
      "variants": {name: {"workdir": str(w), "training": training_grasps(w),
                          "outcome_steps": args.steps if name.endswith("steps") else steps,
                          "accuracy": {m: accuracy(w, m) for m in ("dggn", "baseline")}}
                   for name, w in variants.items()},
      "wall_s": round(time.perf_counter() - t0, 1), "python": platform.python_version()}
  write_result(result, Path(args.out or f"experiments/results/more_data_{args.recipe}.json"))
  return 0


if __name__ == "__main__":
  raise SystemExit(main())
