"""Side by side: the headline figures of several finished runs of a recipe (#7: the one-command run's
tables against a slower, longer run of the same recipe).

Reads each run's ``evaluation.json`` and ``planning.json`` (a workdir's ``results/`` or a folder
under ``experiments/results/`` that holds them) and prints one markdown table: outcome accuracy
(all categories) per elevation and model (Tables I and II), planning success (Table III) per planner
and model, the shape network's test IoU, and the evaluation set's size.

  python experiments/compare_runs.py experiments/results/vr101_h200 \\
      experiments/results/vr101_h100_warp_one_call [--out experiments/results/vr101_runs.md]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from dggn_jax import layout

MODELS = (("baseline", "baseline CNN"), ("dggn", "DGGN"))


def _load(folder: Path, in_workdir) -> dict:
  """A results file from a folder of results, or from a workdir (``in_workdir``: its layout path)."""
  name = in_workdir(folder).name
  for path in (folder / name, in_workdir(folder)):
    if path.exists():
      return json.loads(path.read_text())
  raise FileNotFoundError(f"{folder}: no {name} (there or under results/); give a finished run's "
                          "workdir or a folder of its results")


def rows(folder: Path) -> dict[str, str]:
  """Row label -> formatted figure, for one run."""
  ev, plan = _load(folder, layout.evaluation_file), _load(folder, layout.planning_file)
  try:
    return _rows(ev, plan)
  except KeyError as e:
    raise KeyError(f"{folder}: its results lack {e}; give a finished run's results") from None


def _rows(ev: dict, plan: dict) -> dict[str, str]:
  # planning.json names its simulator since [plan] backend existed; older runs used [eval_label]'s
  out = {"evaluation grasps": f"{sum(ev['eval_grasps'].values()):,}",
         "planning simulator": plan.get("backend", "eval_label's")}
  for key, label in MODELS:
    for elev, table in sorted(ev["outcome"][key].items(), key=lambda kv: float(kv[0])):
      out[f"{label} accuracy at {float(elev):g} deg (%)"] = f"{table['all']:.2f}"
  for planner, t in sorted(plan["tables"].items()):
    for key, label in MODELS:
      out[f"{label} + {planner} success (%)"] = f"{t[key]['all']:.2f}"
  out["shape test voxel IoU"] = f"{ev['shape']['test']['voxel_iou']:.3f}"
  return out


def table(folders: list[Path]) -> str:
  per_run = [rows(f) for f in folders]
  labels = list(dict.fromkeys(k for r in per_run for k in r))
  names = [f.as_posix().removeprefix("experiments/results/") for f in folders]
  lines = ["| figure | " + " | ".join(f"`{n}`" for n in names) + " |",
           "| --- |" + " ---: |" * len(folders)]
  lines += [f"| {k} | " + " | ".join(r.get(k, "-") for r in per_run) + " |" for k in labels]
  return "\n".join(lines) + "\n"


def main(argv=None) -> int:
  ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
  ap.add_argument("runs", nargs="+", type=Path, help="run folders (workdirs or experiments/results/...)")
  ap.add_argument("--out", type=Path, default=None, help="also write the table here (markdown)")
  args = ap.parse_args(argv)
  try:
    text = table(args.runs)
  except (FileNotFoundError, KeyError) as e:
    print(f"compare_runs: {e.args[0]}", file=sys.stderr)
    return 2
  print(text, end="")
  if args.out:
    made = "python experiments/compare_runs.py " + " ".join(f.as_posix() for f in args.runs)
    args.out.write_text(f"Made by `{made}`; each run's report.md is in its folder.\n\n{text}")
  return 0


if __name__ == "__main__":
  raise SystemExit(main())
