"""Self-diagnosis for the report: checks on plain data (the evaluation table, the evaluation grasp
counts, training metrics) that turn a failed run's symptoms into markdown-ready warnings saying
what is wrong and what to do, so that a reader does not take a broken run's numbers for results.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

# How the report names each outcome network (report.py reads them from here).
NAMES = {"baseline": "baseline CNN", "dggn": "DGGN", "oracle": "DGGN, true voxels (oracle)"}
OVERFIT_RISE = 1.25  # last val loss over the lowest one that counts as rising
MIN_VAL_POINTS = 3


def _se_points(n: int, chance: float) -> float:
  """Binomial standard error, in percentage points, of an accuracy near ``chance`` (%) over n."""
  p = chance / 100.0
  return 100.0 * math.sqrt(p * (1.0 - p) / n)


def at_chance(name: str, accuracy_percent: float, n: int, chance: float = 50.0, z: float = 2.0) -> str | None:
  """A warning when an accuracy over ``n`` balanced grasps is within ``z`` binomial standard errors
  of chance (the classifier is no better than a coin), or further than that below it (its
  predictions are anti-correlated with the labels); None otherwise, or when n is 0 or the accuracy
  is missing."""
  if n <= 0 or accuracy_percent is None or not math.isfinite(accuracy_percent):
    return None
  se = _se_points(n, chance)
  band = z * se
  diff = accuracy_percent - chance
  where = f"{name}: {accuracy_percent:.1f} % over {n:,} grasps"
  if abs(diff) <= band:
    return (f"{where} is within {z:g} SE ({band:.1f} points) of chance ({chance:g} %): the network "
            f"learned nothing usable; check its training curves (did the loss fall below ln 2 = 0.693?), "
            f"the labels' success rate, and that training used enough grasps and steps.")
  if diff < -band:
    return (f"{where} is {-diff:.1f} points below chance ({chance:g} %), more than {z:g} SE "
            f"({band:.1f} points): predictions run against the labels; check for inverted labels or a "
            f"sign error in the success logit, and whether the test objects differ from the training ones.")
  return None


def _mean(values: Sequence[float]) -> float:
  return sum(values) / len(values)


def overfitting(name: str, rows: Sequence[dict]) -> str | None:
  """A warning when validation loss rises while training loss falls, from a run's metrics.jsonl
  rows ({"step", "split", "loss", ...}): the last validation loss is over ``OVERFIT_RISE`` times
  the lowest, later than it, while the mean training loss over the last quarter of steps is below
  the mean around the validation minimum (a window a quarter of the run wide, as single-batch train
  losses are noisy). None with fewer than ``MIN_VAL_POINTS`` validation passes or no train rows."""
  def split(s: str) -> list[tuple[int, float]]:
    pts = [(int(r["step"]), float(r["loss"])) for r in rows
           if r.get("split") == s and "step" in r and r.get("loss") is not None]
    return sorted(p for p in pts if math.isfinite(p[1]))
  val, train = split("val"), split("train")
  if len(val) < MIN_VAL_POINTS or not train:
    return None
  best_step, best = min(val, key=lambda p: (p[1], p[0]))
  last_step, last = val[-1]
  if last_step <= best_step or last - best <= (OVERFIT_RISE - 1.0) * abs(best):
    return None
  first, end = min(train[0][0], val[0][0]), max(train[-1][0], last_step)
  quarter = max((end - first) / 4.0, 1.0)
  tail = [v for s, v in train if s >= end - quarter]
  near = [v for s, v in train if abs(s - best_step) <= quarter / 2.0]
  if not near:  # no train row in the window: the one closest to the minimum
    near = [min(train, key=lambda p: abs(p[0] - best_step))[1]]
  if not tail or _mean(tail) >= _mean(near):
    return None
  rise = 100.0 * (last - best) / abs(best) if best else math.inf
  return (f"{name}: validation loss was lowest ({best:.3f}) at step {best_step:,} and rose {rise:.0f} % "
          f"to {last:.3f} by step {last_step:,} while the training loss kept falling "
          f"({_mean(near):.3f} near step {best_step:,}, {_mean(tail):.3f} over the last quarter): the "
          f"network is overfitting; use the checkpoint from step {best_step:,} (keep the best one by "
          f"validation loss), or train fewer steps, on more grasps or objects, or with more regularisation.")


def missing_categories(expected: Sequence[str], grasps_per_category: dict[str, int],
                       what: str = "evaluation grasps") -> list[str]:
  """One warning per expected category with no ``what`` (a count of 0, or absent)."""
  out = []
  for cat in expected:
    n = grasps_per_category.get(cat, 0) or 0
    if n <= 0:
      state = "0" if cat in grasps_per_category else "none recorded"
      out.append(f"Category {cat}: no {what} ({state}), so it has no column in the tables and its "
                 f"accuracy is unknown; check its objects' seed grasps and the balanced labelling of "
                 f"its test scenes (more scenes or seeds, less perturbation noise).")
  return out


def _elevation_key(k) -> float:
  try:
    return float(k)
  except (TypeError, ValueError):
    return math.inf


def diagnose(*, outcome: dict, eval_grasps: dict[str, int], metrics: dict[str, Sequence[dict]],
             categories: Sequence[str]) -> list[str]:
  """All the checks on one run: expected ``categories`` without evaluation grasps, each model's
  "all" accuracy per elevation of ``outcome`` ({model: {elevation: {category: %, "all": %}}}, the
  evaluation.json layout) near or below chance over the sum of ``eval_grasps``, and overfitting in
  each training run of ``metrics`` ({run name: metrics.jsonl rows}). Missing categories first,
  then accuracy, then training."""
  warnings = missing_categories(categories, eval_grasps)
  n = int(sum(eval_grasps.values()))
  for model, table in outcome.items():
    for el in sorted(table, key=_elevation_key):
      acc = table[el].get("all") if isinstance(table[el], dict) else None
      if acc is None:
        continue
      e = _elevation_key(el)
      label = f"{NAMES.get(model, model)} at {f'{e:g}' if math.isfinite(e) else el} deg"
      if (w := at_chance(label, float(acc), n)) is not None:
        warnings.append(w)
  for run, rows in metrics.items():
    if (w := overfitting(run, rows)) is not None:
      warnings.append(w)
  return warnings
