"""Does fine-tuning the shape network jointly with the outcome network help? (issue 5)

The paper trains the outcome network with the pre-trained shape network frozen. This takes a
finished workdir (any recipe), copies its data and its pre-trained shape network into a second
workdir, trains DGGN's outcome stage there again with ``outcome.freeze_shape=false`` (same steps,
rate and seed) and evaluates both on the same balanced test sets (run it again to resume):

    python experiments/joint_finetune.py --workdir runs/quickstart [--recipe quickstart]
        [--out experiments/results/joint_finetune_quickstart.json]

Reported: outcome accuracy per elevation (all categories) of the frozen and the joint run, the
difference, the binomial standard error of one cell, and both runs' training wall time.
"""

from __future__ import annotations

import argparse
import json
import platform
import shutil
import subprocess
import sys
import time
from pathlib import Path

from dggn_jax import layout
from dggn_jax.evaluate import se_points

# What the copy takes from the finished workdir: data, renders, labels and the shape network.
_SHARED = (*layout.DATA_ENTRIES, layout.run_entry("dggn", "shape"), layout.run_entry("baseline", "outcome"))


def accuracy(workdir: Path, model: str = "dggn") -> dict:
  """Outcome accuracy (%) per elevation, all categories, of ``model`` in a workdir's evaluation."""
  ev = json.loads(layout.evaluation_file(workdir).read_text())
  return {elev: cells["all"] for elev, cells in ev["outcome"][model].items()}


def trained_model(workdir: Path, model: str = "dggn"):
  """The ModelConfig ``model``'s outcome network in ``workdir`` was trained with (its checkpoint's
  config; ``recipe.json`` follows whichever recipe ran there last). Experiments pin its input
  options (``model.pregrasp``, ``model.action_frame``) in their reruns through ``model_setting``,
  so that a rerun changes only what the experiment means to change."""
  from dggn_jax.models import ModelConfig
  from dggn_jax.train.checkpoint import has_config, load_config
  path = layout.checkpoints_dir(layout.run_dir(workdir, model, "outcome"))
  if not has_config(path):
    raise SystemExit(f"{workdir} has no trained {model} outcome network ({path}); run the pipeline first")
  return ModelConfig.from_dict(load_config(path)["model"])


def model_setting(field: str, value: str) -> str:
  """The ``--set`` of a string field of the recipe's [model] section."""
  return f'model.{field}="{value}"'


def compare_accuracy(workdirs: dict, models=("dggn", "baseline")) -> tuple[dict, dict]:
  """For two workdirs {name: path} (reference first): accuracy per elevation of each model in each,
  keyed "<model>_<name>", and per model the second's minus the reference's, in points."""
  (ref, _), (new, _) = workdirs.items()
  acc = {f"{m}_{name}": accuracy(w, m) for m in models for name, w in workdirs.items()}
  diff = {m: {e: round(acc[f"{m}_{new}"][e] - acc[f"{m}_{ref}"][e], 2) for e in acc[f"{m}_{ref}"]}
          for m in models}
  return acc, diff


def copy_parts(src: Path, dest: Path, names) -> None:
  """Copy the named files and folders of workdir ``src`` into ``dest`` (those already there stay)."""
  dest.mkdir(parents=True, exist_ok=True)
  for name in names:
    if (dest / name).exists():
      continue
    if (src / name).is_dir():
      shutil.copytree(src / name, dest / name)
    elif (src / name).exists():
      (dest / name).parent.mkdir(parents=True, exist_ok=True)
      shutil.copy2(src / name, dest / name)


def eval_grasps(workdir: Path) -> int:
  """Number of balanced test grasps in a finished workdir's evaluation."""
  ev = json.loads(layout.evaluation_file(workdir).read_text())
  return sum(ev["eval_grasps"].values())


def finished_workdir(argv, description: str, add_arguments=None) -> tuple[argparse.Namespace, Path]:
  """The experiments' command line (--workdir, --recipe, --out, and what ``add_arguments(parser)``
  adds) and the finished workdir it names."""
  ap = argparse.ArgumentParser(description=description, formatter_class=argparse.RawDescriptionHelpFormatter)
  ap.add_argument("--workdir", required=True, help="a workdir whose pipeline ran to 'evaluate'")
  ap.add_argument("--recipe", default="quickstart", help="the recipe that workdir was made with")
  ap.add_argument("--out", default=None)
  if add_arguments is not None:
    add_arguments(ap)
  args = ap.parse_args(argv)
  workdir = Path(args.workdir)
  if not layout.evaluation_file(workdir).exists():
    raise SystemExit(f"{workdir} has no results/evaluation.json: run the pipeline to 'evaluate' first")
  return args, workdir


def rerun(recipe: str, workdir: Path, stages, *settings: str) -> float:
  """``dggn reproduce`` of ``stages`` in ``workdir`` with a ``--set`` per setting; returns its wall seconds."""
  t0 = time.perf_counter()
  cmd = [sys.executable, "-m", "dggn_jax.cli", "reproduce", "--recipe", recipe, "--workdir",
         str(workdir), "--stages", *stages, "--no-progress"]
  for setting in settings:
    cmd += ["--set", setting]
  print(" ".join(cmd), flush=True)
  subprocess.run(cmd, check=True)
  return time.perf_counter() - t0


def write_result(result: dict, out: Path) -> None:
  out.parent.mkdir(parents=True, exist_ok=True)
  out.write_text(json.dumps(result, indent=1) + "\n")
  print(json.dumps(result, indent=1))


def _train_seconds(workdir: Path) -> list:
  """Wall time of each call of the train_dggn stage (the first trains; a resumed one checks)."""
  rec = json.loads(layout.stages_file(workdir).read_text())["train_dggn"]
  return [c["seconds"] for c in rec.get("calls", [{"seconds": rec["seconds"]}])]


def main(argv=None) -> int:
  args, frozen = finished_workdir(argv, __doc__)
  recipe_json = json.loads(layout.recipe_file(frozen).read_text())
  if not recipe_json["outcome"].get("freeze_shape", True):
    raise SystemExit(f"{frozen} was trained jointly already; give the paper's (frozen) workdir")
  joint = frozen.with_name(frozen.name + "_joint")  # an existing one resumes
  copy_parts(frozen, joint, _SHARED)
  trained = trained_model(frozen)
  wall = rerun(args.recipe, joint, ["train_dggn", "evaluate"], "outcome.freeze_shape=false",
               model_setting("pregrasp", trained.pregrasp), model_setting("action_frame", trained.action_frame))
  a_frozen, a_joint = accuracy(frozen), accuracy(joint)
  n = eval_grasps(frozen)
  result = {
      "experiment": "joint fine-tuning of the shape network in DGGN's outcome stage",
      "recipe": args.recipe, "frozen_workdir": str(frozen), "joint_workdir": str(joint),
      "eval_grasps": n, "se_points_at_75pct": se_points(n, 0.75),
      "accuracy_frozen": a_frozen, "accuracy_joint": a_joint,
      "joint_minus_frozen": {e: round(a_joint[e] - a_frozen[e], 2) for e in a_frozen},
      "train_dggn_s_per_call": {"frozen": _train_seconds(frozen), "joint": _train_seconds(joint)},
      "wall_s": round(wall, 1), "python": platform.python_version(),
  }
  write_result(result, Path(args.out or f"experiments/results/joint_finetune_{args.recipe}.json"))
  return 0


if __name__ == "__main__":
  raise SystemExit(main())
