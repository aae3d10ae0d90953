"""The report's self-diagnosis: each warning fires on a constructed failure and stays quiet on a
healthy run."""

from __future__ import annotations

import math

import pytest

from dggn_jax import diagnostics as dg


def test_at_chance_fires_within_two_se():
  w = dg.at_chance("DGGN at 15 deg", 51.2, 3000)
  assert w is not None
  assert w.startswith("DGGN at 15 deg: 51.2 % over 3,000 grasps")
  assert "2 SE (1.8 points)" in w  # 2 * 100 * sqrt(0.25 / 3000) = 1.83


@pytest.mark.parametrize("acc, n", [(76.5, 3000), (52.0, 20000), (60.0, 200)])
def test_at_chance_quiet_when_clear_of_chance(acc, n):
  assert dg.at_chance("DGGN", acc, n) is None


def test_at_chance_small_n_and_edges():
  assert dg.at_chance("DGGN", 56.0, 100) is not None  # 2 SE = 10 points over 100 grasps
  assert dg.at_chance("DGGN", 56.0, 100, z=1.0) is None  # 1 SE = 5 points
  assert dg.at_chance("DGGN", 50.0, 0) is None
  assert dg.at_chance("DGGN", math.nan, 100) is None


def test_at_chance_below_chance():
  w = dg.at_chance("baseline CNN at 30 deg", 40.0, 3000)
  assert w is not None and "below chance" in w and "10.0 points" in w


def _rows(val, train, val_every=1000, train_every=250):
  rows = [{"step": (i + 1) * train_every, "split": "train", "loss": v, "samples_per_s": 100.0}
          for i, v in enumerate(train)]
  rows += [{"step": (i + 1) * val_every, "split": "val", "loss": v, "accuracy": 0.7} for i, v in enumerate(val)]
  return sorted(rows, key=lambda r: r["step"])  # the file's order: interleaved


def _falling(n=20, start=0.69, end=0.2):
  return [start + (end - start) * i / (n - 1) for i in range(n)]


def test_overfitting_fires():
  rows = _rows(val=[0.65, 0.50, 0.42, 0.48, 0.56], train=_falling())
  w = dg.overfitting("DGGN outcome", rows)
  assert w is not None
  assert "lowest (0.420) at step 3,000" in w and "rose 33 %" in w and "step 5,000" in w


def test_overfitting_quiet_when_healthy():
  assert dg.overfitting("DGGN outcome", _rows(val=[0.65, 0.55, 0.50, 0.48, 0.47], train=_falling())) is None


def test_overfitting_quiet_on_small_rise():
  assert dg.overfitting("x", _rows(val=[0.65, 0.50, 0.42, 0.44, 0.50], train=_falling())) is None  # +19 %


def test_overfitting_quiet_when_train_rises_too():
  rising = list(reversed(_falling()))  # diverging, not overfitting
  assert dg.overfitting("x", _rows(val=[0.65, 0.50, 0.42, 0.48, 0.56], train=rising)) is None


def test_overfitting_needs_three_val_points():
  assert dg.overfitting("x", _rows(val=[0.42, 0.70], train=_falling())) is None
  assert dg.overfitting("x", _rows(val=[0.65, 0.42, 0.70], train=[])) is None


def test_overfitting_ignores_val_rows_without_loss():
  rows = _rows(val=[0.65, 0.50, 0.42, 0.48, 0.56], train=_falling())
  rows.append({"step": 6000, "split": "val", "accuracy": 0.7})
  assert dg.overfitting("x", rows) is not None


def test_missing_categories():
  w = dg.missing_categories(["bottle", "bowl", "mug"], {"bottle": 1200, "bowl": 0})
  assert len(w) == 2
  assert "bowl" in w[0] and "(0)" in w[0] and "mug" in w[1] and "none recorded" in w[1]
  assert dg.missing_categories(["bottle", "bowl"], {"bottle": 1, "bowl": 2}) == []


CATS = ["bottle", "bowl", "mug"]


def _outcome(dggn_all: float) -> dict:
  cells = lambda a: {"bottle": a + 1, "bowl": a - 1, "mug": a, "all": a}
  return {"baseline": {"15.0": cells(71.0), "30.0": cells(69.5)},
          "dggn": {"15.0": cells(dggn_all), "30.0": cells(75.3)}}


def test_diagnose_quiet_on_healthy_run():
  metrics = {"DGGN outcome": _rows(val=[0.65, 0.55, 0.50, 0.48, 0.47], train=_falling())}
  assert dg.diagnose(outcome=_outcome(76.5), eval_grasps={"bottle": 1000, "bowl": 1000, "mug": 1000},
                     metrics=metrics, categories=CATS) == []


def test_diagnose_reports_each_fault():
  metrics = {"DGGN outcome": _rows(val=[0.65, 0.50, 0.42, 0.48, 0.56], train=_falling()),
             "baseline outcome": _rows(val=[0.65, 0.55, 0.50, 0.48, 0.47], train=_falling())}
  w = dg.diagnose(outcome=_outcome(51.2), eval_grasps={"bottle": 1500, "bowl": 1500, "mug": 0},
                  metrics=metrics, categories=CATS)
  assert len(w) == 3, w
  assert w[0].startswith("Category mug")
  assert w[1].startswith("DGGN at 15 deg: 51.2 % over 3,000 grasps")
  assert w[2].startswith("DGGN outcome: validation loss")
