"""The statistics behind the tables (seeds, intervals, AUC), headline.json's schema and the oracle's
true-voxel path, each against an independent reference."""

from __future__ import annotations

import dataclasses
import itertools
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from dggn_jax import headline, plan_eval, stats
from dggn_jax.models import ModelConfig, build
from dggn_jax.models.networks import apply
from dggn_jax.recipe import recipe_from_dict
from dggn_jax.train import steps
from dggn_jax.train.config import TrainConfig

T_975 = {1: 12.706204736, 2: 4.302652730, 4: 2.776445105}  # Student t quantiles, from tables


def test_seed_tables_average_leaf_by_leaf():
  a = {"15.0": {"cup": 60.0, "all": 62.0}, "30.0": {"cup": 50.0, "all": 55.0}}
  b = {"15.0": {"cup": 70.0, "all": 66.0}, "30.0": {"cup": 54.0, "all": 57.0}}
  c = {"15.0": {"cup": 65.0, "all": 70.0}, "30.0": {"all": 59.0}}  # no cup cell in this seed
  mean, sd = stats.mean_tables([a, b, c])
  assert mean["15.0"]["cup"] == pytest.approx(65.0) and mean["15.0"]["all"] == pytest.approx(66.0)
  assert mean["30.0"]["cup"] == pytest.approx(52.0)  # over the two seeds that have it
  assert sd["15.0"]["all"] == pytest.approx(math.sqrt(((62 - 66) ** 2 + 0 + (70 - 66) ** 2) / 2))
  one_mean, one_sd = stats.mean_tables([a])
  assert one_mean == a and one_sd["15.0"]["all"] is None
  with pytest.raises(ValueError):
    stats.mean_tables([])


@pytest.mark.parametrize("n", [2, 3, 5])
def test_paired_interval_is_the_t_interval_of_the_differences(n):
  rng = np.random.default_rng(n)
  a, b = rng.normal(65, 2, n), rng.normal(62, 2, n)
  p = stats.paired_interval(a, b)
  d = a - b
  sd = math.sqrt(sum((x - d.mean()) ** 2 for x in d) / (n - 1))
  half = T_975[n - 1] * sd / math.sqrt(n)
  assert p["mean"] == pytest.approx(d.mean()) and p["std"] == pytest.approx(sd)
  assert (p["low"], p["high"]) == pytest.approx((d.mean() - half, d.mean() + half), rel=1e-8)
  assert p["per_seed"] == pytest.approx(list(d)) and p["n"] == n
  single = stats.paired_interval([70.0], [60.0])
  assert single["mean"] == 10.0 and single["low"] is None and single["high"] is None
  with pytest.raises(ValueError, match="equally long"):
    stats.paired_interval([1.0, 2.0], [1.0])


def test_wilson_interval_matches_its_formula_and_bounds():
  lo, hi = stats.wilson_interval(5, 10)  # the textbook case: 0.2366 .. 0.7634
  assert (lo, hi) == pytest.approx((0.236593, 0.763407), abs=1e-5)
  assert stats.wilson_interval(0, 20)[0] == 0.0 and 0 < stats.wilson_interval(0, 20)[1] < 0.2
  assert stats.wilson_interval(20, 20)[1] == 1.0
  for bad in ((3, 0), (-1, 5), (6, 5)):
    with pytest.raises(ValueError):
      stats.wilson_interval(*bad)


def test_roc_auc_is_the_fraction_of_correctly_ordered_pairs():
  rng = np.random.default_rng(0)
  scores = np.round(rng.normal(size=60), 1)  # rounded: ties occur and count half
  labels = rng.random(60) < 0.4
  pairs = [(1.0 if p > q else 0.5 if p == q else 0.0) for p, q in
           itertools.product(scores[labels], scores[~labels])]
  assert stats.roc_auc(scores, labels) == pytest.approx(np.mean(pairs))
  assert stats.roc_auc([0.1, 0.9], [False, True]) == 1.0
  assert stats.roc_auc([0.1, 0.9], [True, True]) is None


def test_planning_rows_pool_over_seeds_with_a_wilson_interval():
  rows = [{"cup": 50.0, "all": 40.0, "searches": 10, "successes": 4, "mean_steps_to_success": 2.0, "seconds": 1.0},
          {"cup": 70.0, "all": 60.0, "searches": 10, "successes": 6, "mean_steps_to_success": 4.0, "seconds": 2.0}]
  row = plan_eval.pooled_row(rows)
  assert row["all"] == 50.0 and row["cup"] == 60.0 and row["successes"] == 10 and row["seconds"] == 3.0
  assert row["spread"]["trials"] == 20 and row["spread"]["seeds"] == 2
  assert row["spread"]["interval"] == pytest.approx([100 * x for x in stats.wilson_interval(10, 20)])
  assert row["spread"]["std"]["all"] == pytest.approx(math.sqrt(200))
  with pytest.raises(ValueError, match="same searches"):
    plan_eval.pooled_row([rows[0], dict(rows[1], searches=11)])


def _evaluation(seeds: int) -> dict:
  tables = [{"15.0": {"cup": 60.0 + k, "bowl": 70.0, "all": 65.0 + k}} for k in range(seeds)]
  mean, sd = stats.mean_tables(tables)
  return {"outcome": {"dggn": mean, "baseline": mean}, "outcome_std": {"dggn": sd, "baseline": sd},
          "outcome_seeds": {"dggn": tables, "baseline": tables}, "seeds": seeds,
          "eval_grasps": {"cup": 400, "bowl": 300},
          "shape": {"test": {"voxel_iou": 0.3, "by_category": {"voxel_iou": {"cup": 0.2, "bowl": 0.4}}}}}


def test_headline_has_its_schema_and_names_missing_categories():
  r = recipe_from_dict({"seeds": 2, "perturbation": {"pos_std": 0.02, "rot_std": 0.17},
                        "evaluate": {"elevations": [15.0]}})
  planning = {"searches": 12, "seeds_tables": {"cem": {"dggn": [{"all": 50.0}, {"all": 60.0}],
                                                       "baseline": [{"all": 40.0}, {"all": 45.0}]}}}
  stages = {"label": {"grasps": 1000, "successes": 120}}
  h = headline.build_headline(recipe=r, device="cpu", stages=stages, evaluation=_evaluation(2), planning=planning,
                              commit="abc")
  headline.check_headline(h)
  assert h["seeds"] == [0, 1] and h["perturbation"]["validation"] == [0.02, 0.17]
  assert h["elevations"]["15"]["dggn"] == [65.0, 66.0]
  assert h["planning"] == {"dggn_cem": [50.0, 60.0], "baseline_cem": [40.0, 45.0], "searches": 12}
  assert (h["train_grasps"], h["train_successes"]) == (1000, 120)
  assert h["categories"]["cup"] == {"grasps": 400, "dggn": 60.5, "baseline": 60.5}
  assert h["categories"]["plate"] == {"grasps": 0, "dggn": None, "baseline": None}
  assert set(h["missing_categories"]) == {"bottle", "plate", "mug", "sugarbowl", "teapot"}
  assert h["shape_iou_test_by_category"] == {"cup": 0.2, "bowl": 0.4}
  broken = dict(h, elevations={"15": {"dggn": [65.0]}})  # one value for two seeds
  with pytest.raises(ValueError, match="1 values for 2 seeds"):
    headline.check_headline(broken)
  with pytest.raises(ValueError, match="lacks"):
    headline.check_headline({k: v for k, v in h.items() if k != "perturbation"})


TINY_MODEL = ModelConfig(image_size=32, identity_dim=16, shape_widths=(8, 8), decoder_widths=(8, 8, 4),
                         state_widths=(8, 8), state_dim=16, local_widths=(8,), local_dim=8, hidden_dim=16,
                         num_samples=8, pregrasp="scene")


def test_the_oracle_takes_the_given_grid_not_the_predicted_one():
  graphdef, params = build(TINY_MODEL, 0)
  rng = np.random.default_rng(0)
  b = 3
  rgbd = jnp.asarray(rng.normal(size=(b, 32, 32, 4)), jnp.float32)
  view = jnp.tile(jnp.eye(4)[None], (b, 1, 1)).at[:, 2, 3].set(-0.6)
  action = jnp.asarray(np.c_[rng.normal(0, 0.02, (b, 3)), np.zeros((b, 3))], jnp.float32)
  R = TINY_MODEL.voxel_grid.resolution
  full, empty = jnp.ones((b, R, R, R)), jnp.zeros((b, R, R, R))
  predict = lambda occ: apply(graphdef, params, "predict", rgbd, view, action, occupancy=occ)
  predicted = apply(graphdef, params, "predict", rgbd, view, action)
  assert not np.allclose(predict(full), predict(empty))  # the grid reaches the logits
  occ = apply(graphdef, params, "shape.decoder", apply(graphdef, params, "shape.encode", rgbd[:, None], view[:, None]))
  np.testing.assert_allclose(predict(occ), predicted, rtol=1e-5, atol=1e-5)  # given its own grid: the same
  grouped = apply(graphdef, params, "predict_grouped", rgbd, view, action[:, None], occupancy=full)
  np.testing.assert_allclose(grouped[:, 0], predict(full), rtol=1e-5, atol=1e-5)


def test_true_geometry_training_samples_each_grasps_own_scene_voxels():
  views = steps.SceneViews(rgb=jnp.zeros((2, 2, 32, 32, 3), jnp.uint8), depth=jnp.ones((2, 2, 32, 32)),
                           mask=jnp.zeros((2, 2, 32, 32), jnp.uint8), view=jnp.tile(jnp.eye(4), (2, 2, 1, 1)),
                           projection=jnp.tile(jnp.eye(4), (2, 2, 1, 1)), near=0.1, far=2.0)
  R = TINY_MODEL.voxel_grid.resolution
  voxels = jnp.stack([jnp.zeros((R, R, R), jnp.uint8), jnp.ones((R, R, R), jnp.uint8)])
  grasps = steps.Grasps(scene=jnp.array([0, 1, 1, 0], jnp.int32), action=jnp.zeros((4, 6)),
                        label=jnp.array([0.0, 1.0, 1.0, 0.0]))
  batch = steps.sample_outcome_batch(jax.random.PRNGKey(0), views, grasps, jnp.array([0, 1]), 16, voxels=voxels)
  # scene 1's grasps succeed here, so the label tells which scene's grid each row must carry
  np.testing.assert_array_equal(batch["voxels"].mean((1, 2, 3)), batch["label"])
  graphdef, params = build(TINY_MODEL, 0)
  cfg = TrainConfig(stage="outcome", true_geometry=True)
  loss = lambda vox: steps.outcome_loss(graphdef, params, dict(batch, voxels=vox), TINY_MODEL, cfg)[0]
  assert float(loss(batch["voxels"])) != pytest.approx(float(loss(jnp.zeros_like(batch["voxels"]))))
  predicted = steps.outcome_loss(graphdef, params, batch, TINY_MODEL, dataclasses.replace(cfg, true_geometry=False))[0]
  assert float(predicted) != pytest.approx(float(loss(batch["voxels"])))
  with pytest.raises(ValueError, match="outcome stage only"):
    TrainConfig(stage="shape", true_geometry=True)


def test_the_headline_commit_says_when_the_code_differs_from_it(tmp_path):
  import subprocess
  assert headline.source_commit(tmp_path) is None  # not a git checkout
  run = lambda *a: subprocess.run(["git", "-C", str(tmp_path), *a], check=True, capture_output=True)
  run("init", "-q")
  (tmp_path / "f.py").write_text("x = 1\n")
  run("add", "f.py")
  run("-c", "user.name=t", "-c", "user.email=t@t", "commit", "-q", "-m", "m")
  clean = headline.source_commit(tmp_path)
  assert len(clean) == 40 and "+" not in clean
  (tmp_path / "f.py").write_text("x = 2\n")
  assert headline.source_commit(tmp_path) == clean + "+dirty"
