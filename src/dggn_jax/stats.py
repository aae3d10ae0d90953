"""The statistics behind the report's cells: means and spreads over training seeds, the paired
difference of two methods with a t interval across seeds, binomial (Wilson) intervals of planning
success rates, and ROC AUC. Pure NumPy / SciPy on plain numbers, so every cell can be recomputed
from ``evaluation.json`` and ``planning.json`` by hand.
"""

from __future__ import annotations

import math
from typing import Sequence

import numpy as np
from scipy import stats as _scipy


def mean_std(values: Sequence[float]) -> tuple[float, float | None]:
  """Mean and sample standard deviation (ddof 1; None for a single value) of per-seed figures."""
  x = np.asarray(values, np.float64)
  if x.size == 0:
    raise ValueError("mean_std needs at least one value")
  return float(x.mean()), (float(x.std(ddof=1)) if x.size > 1 else None)


def mean_tables(tables: Sequence[dict]) -> tuple[dict, dict]:
  """(mean, std) of nested per-seed tables ({key: {key: number}}, the same keys in each): every
  leaf the mean / sample std over the seeds (std None with one seed). A key missing from some
  seed's table is averaged over the seeds that have it."""
  if not tables:
    raise ValueError("mean_tables needs at least one table")

  def walk(parts):
    if isinstance(parts[0], dict):
      keys = list(dict.fromkeys(k for p in parts for k in p))
      pairs = {k: walk([p[k] for p in parts if k in p]) for k in keys}
      return {k: v[0] for k, v in pairs.items()}, {k: v[1] for k, v in pairs.items()}
    return mean_std(parts)

  return walk(list(tables))


def paired_interval(a: Sequence[float], b: Sequence[float], level: float = 0.95) -> dict:
  """The paired difference a - b over seeds (seed k of a against seed k of b): mean, sample std,
  and the two-sided t interval at ``level`` (low/high None with fewer than two seeds)."""
  a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
  if a.shape != b.shape or a.ndim != 1 or a.size == 0:
    raise ValueError(f"paired_interval needs two equally long, non-empty lists, got {a.shape} and {b.shape}")
  d = a - b
  n = d.size
  mean = float(d.mean())
  if n < 2:
    return {"mean": mean, "std": None, "low": None, "high": None, "n": 1, "level": level,
            "per_seed": d.tolist()}
  sd = float(d.std(ddof=1))
  half = float(_scipy.t.ppf(0.5 + level / 2, n - 1)) * sd / math.sqrt(n)
  return {"mean": mean, "std": sd, "low": mean - half, "high": mean + half, "n": n, "level": level,
          "per_seed": d.tolist()}


def wilson_interval(successes: int, n: int, level: float = 0.95) -> tuple[float, float]:
  """The Wilson score interval (fractions) of a binomial rate of ``successes`` in ``n`` trials."""
  if n < 1:
    raise ValueError(f"a binomial interval needs n >= 1 trials, got {n}")
  if not 0 <= successes <= n:
    raise ValueError(f"successes must be in [0, n={n}], got {successes}")
  z = float(_scipy.norm.ppf(0.5 + level / 2))
  p = successes / n
  centre = (p + z * z / (2 * n)) / (1 + z * z / n)
  half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
  return max(0.0, centre - half), min(1.0, centre + half)


def roc_auc(scores: Sequence[float], labels: Sequence[bool]) -> float | None:
  """Area under the ROC curve of ``scores`` for binary ``labels`` (the Mann-Whitney statistic,
  ties counted half); None when one class is absent."""
  s, y = np.asarray(scores, np.float64).ravel(), np.asarray(labels, bool).ravel()
  if s.shape != y.shape:
    raise ValueError(f"scores and labels differ in length: {s.shape} vs {y.shape}")
  n_pos, n_neg = int(y.sum()), int((~y).sum())
  if n_pos == 0 or n_neg == 0:
    return None
  ranks = _scipy.rankdata(s)  # average ranks: ties count half
  return float((ranks[y].sum() - n_pos * (n_pos + 1) / 2) / (n_pos * n_neg))
