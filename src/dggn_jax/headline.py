"""``report/headline.json``: a run's headline figures in one machine-readable file.

Everything in it is read from the workdir's records (``recipe.json``, ``stages.json``,
``results/evaluation.json`` and ``results/planning.json``), so two runs compare by their headlines
alone. ``check_headline`` states the schema; the report stage writes the file with it.
"""

from __future__ import annotations

import subprocess
from pathlib import Path

from dggn_jax.objects.asset import CATEGORIES, category_order

SCHEMA = {
    "recipe": str, "device": str, "commit": (str, type(None)), "seeds": list,
    "perturbation": dict, "train_grasps": int, "train_successes": int, "elevations": dict,
    "categories": dict, "shape_iou_test": (float, type(None)), "shape_iou_test_by_category": dict,
    "planning": dict, "missing_categories": list,
}


def source_commit(where: Path | None = None) -> str | None:
  """The git commit of the source tree this package runs from, with "+dirty" when its files differ
  from that commit (the numbers then come from uncommitted code); None outside a git checkout."""
  where = Path(__file__).parent if where is None else Path(where)
  try:
    head = subprocess.run(["git", "-C", str(where), "rev-parse", "HEAD"], capture_output=True, text=True,
                          timeout=10)
    if head.returncode != 0 or not head.stdout.strip():
      return None
    dirty = subprocess.run(["git", "-C", str(where), "status", "--porcelain", "--untracked-files=no", "--", "."],
                           capture_output=True, text=True, timeout=10)
  except (OSError, subprocess.SubprocessError):
    return None
  return head.stdout.strip() + ("+dirty" if dirty.stdout.strip() else "")


def _cell(table: dict, el: str) -> dict:
  return table.get(el, table.get(float(el), {})) if isinstance(table, dict) else {}


def build_headline(*, recipe, device: str, stages: dict, evaluation: dict | None, planning: dict | None,
                   commit: str | None) -> dict:
  """The headline dict (``SCHEMA``) of one run; figures the run has not made are absent values
  (empty lists or None), never invented."""
  seeds = list(range(recipe.seeds))
  label = stages.get("label", {})
  out = {"recipe": recipe.name, "device": device, "commit": commit, "seeds": seeds,
         "perturbation": recipe.perturbation_laws(),
         "train_grasps": int(label.get("grasps", 0)), "train_successes": int(label.get("successes", 0)),
         "elevations": {}, "categories": {}, "shape_iou_test": None, "shape_iou_test_by_category": {},
         "planning": {}, "missing_categories": []}
  test_categories = list(CATEGORIES)
  if evaluation:
    per_seed = evaluation.get("outcome_seeds", {})
    for el in recipe.evaluate.elevations:
      key = str(float(el))
      out["elevations"][f"{el:g}"] = {m: [_cell(t, key).get("all") for t in tables] for m, tables in per_seed.items()}
    first = str(float(recipe.evaluate.elevations[0]))
    grasps = evaluation.get("eval_grasps", {})
    test_categories = category_order(list(grasps) + list(CATEGORIES))
    for cat in test_categories:
      row = {"grasps": int(grasps.get(cat, 0))}
      for m in ("dggn", "baseline", "oracle"):
        if m in evaluation["outcome"]:
          row[m] = _cell(evaluation["outcome"][m], first).get(cat)
      out["categories"][cat] = row
    shape = evaluation.get("shape", {}).get("test", {})
    out["shape_iou_test"] = shape.get("voxel_iou")
    out["shape_iou_test_by_category"] = dict(shape.get("by_category", {}).get("voxel_iou", {}))
    if "fscore" in shape:
      out["shape_fscore_test"] = shape["fscore"]
      out["shape_fscore_test_by_category"] = dict(shape.get("by_category", {}).get("fscore", {}))
  out["missing_categories"] = [c for c in test_categories if not out["categories"].get(c, {}).get("grasps")]
  if planning:
    seeds_tables = planning.get("seeds_tables", {})
    for name, models in seeds_tables.items():
      short = "cem" if name == "cem" else name
      for m, rows in models.items():
        out["planning"][f"{m}_{short}"] = [r["all"] for r in rows]
    out["planning"]["searches"] = int(planning.get("searches", 0))
  return out


def check_headline(d: dict) -> None:
  """Raise ValueError unless ``d`` has the headline's keys and types (``SCHEMA``)."""
  missing = [k for k in SCHEMA if k not in d]
  if missing:
    raise ValueError(f"headline lacks {missing}")
  for k, t in SCHEMA.items():
    if not isinstance(d[k], t):
      raise ValueError(f"headline {k} is {type(d[k]).__name__}, not {t}")
  for split in ("train", "validation", "test"):
    law = d["perturbation"].get(split)
    if not (isinstance(law, list) and len(law) == 2):
      raise ValueError(f"headline perturbation.{split} must be [pos_std m, rot_std rad], got {law!r}")
  for el, models in d["elevations"].items():
    for m, values in models.items():
      if len(values) != len(d["seeds"]):
        raise ValueError(f"headline elevations.{el}.{m} has {len(values)} values for {len(d['seeds'])} seeds")
