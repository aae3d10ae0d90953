"""Evaluation tables and shape quality on synthetic data with a tiny untrained model."""

import sys
from pathlib import Path

import numpy as np
import pytest

from dggn_jax import evaluate, rig
from dggn_jax.models import build, preprocess_rgbd
from dggn_jax.models.networks import apply
from dggn_jax.objects.asset import CATEGORIES

sys.path.insert(0, str(Path(__file__).parent))
import train_worker  # noqa: E402


@pytest.fixture(scope="module")
def setup():
  data = train_worker.data()
  graphdef, params = build(train_worker.TINY)
  angles = rig.CameraRig(height=16, width=16).view_angles_deg()
  cats = np.array([CATEGORIES[i % 3] for i in range(data.views.rgb.shape[0])])
  return data, graphdef, params, angles, cats


def test_outcome_table_is_the_mean_correctness_over_azimuths(setup):
  data, graphdef, params, angles, cats = setup
  g = data.val_grasps
  table = evaluate.outcome_table(graphdef, params, data.views, g, cats, angles, elevations=(15.0, 60.0),
                                 batch=8)
  assert set(table) == {15.0, 60.0}
  labels = np.asarray(g.label) > 0.5
  views60 = np.nonzero(angles[:, 1] == 60.0)[0]
  correct = np.mean([(evaluate.outcome_logits(graphdef, params, data.views, g,
                                               np.full(len(labels), v), 8) > 0) == labels
                     for v in views60], axis=0)
  assert table[60.0]["all"] == pytest.approx(100 * correct.mean())
  c = cats[np.asarray(g.scene)][0]
  assert table[60.0][c] == pytest.approx(100 * correct[cats[np.asarray(g.scene)] == c].mean())
  with pytest.raises(ValueError, match="elevation"):
    evaluate.outcome_table(graphdef, params, data.views, g, cats, angles, elevations=(20.0,))


def test_logits_do_not_depend_on_batch_padding(setup):
  data, graphdef, params, _, _ = setup
  g = data.val_grasps
  v = np.zeros(len(g.label), np.int64)
  np.testing.assert_allclose(evaluate.outcome_logits(graphdef, params, data.views, g, v, 3),
                             evaluate.outcome_logits(graphdef, params, data.views, g, v, 16), atol=1e-5)


def test_shape_quality_is_one_against_its_own_prediction(setup):
  data, graphdef, params, _, _ = setup
  views = data.views
  rgbd = preprocess_rgbd(views.rgb[:, 0], views.depth[:, 0], views.near, views.far)[:, None]
  own = np.asarray(apply(graphdef, params, "shape", rgbd, views.view[:, :1]) > 0.5)
  q = evaluate.shape_quality(graphdef, params, train_worker.TINY, views, own, [0], batch=4)
  assert q["voxel_iou"] == pytest.approx(1.0)
  q_empty = evaluate.shape_quality(graphdef, params, train_worker.TINY, views, np.zeros_like(own), [0], 4)
  assert q_empty["voxel_iou"] == 0.0 and q["depth_l1_m"] >= 0


def test_markdown_table_bolds_the_best_and_prints_the_floor():
  md = evaluate.markdown_table({"baseline CNN": {"cup": 60.0, "all": 61.0},
                                "DGGN": {"cup": 70.0, "all": 71.0}}, "Table I")
  assert "| DGGN | **70.00** | **71.00** |" in md and "| random guess | 50.00 | 50.00 |" in md


def test_grouped_view_logits_equal_per_grasp_logits(setup):
  """view_logits runs the shape network once per scene; the numbers must not change."""
  data, graphdef, params, _, _ = setup
  for g in (data.val_grasps, data.train_grasps):
    v = 3
    per_grasp = evaluate.outcome_logits(graphdef, params, data.views, g, np.full(len(g.label), v), 16)
    for batch in (5, 64):
      np.testing.assert_allclose(evaluate.view_logits(graphdef, params, data.views, g, v, batch),
                                 per_grasp, atol=1e-4)


def test_binomial_standard_error_in_points():
  from dggn_jax.evaluate import se_points
  assert se_points(400) == 2.5 and se_points(300, 0.75) == 2.5  # 100 sqrt(p (1 - p) / n)
  assert se_points(0) == 50.0  # no grasps: the widest error, not a division by zero


def test_a_precompiled_scoring_program_is_loaded_not_compiled(setup, compile_cache):
  """precompile_grouped from parameter shapes (with the sharding trained parameters have) puts the
  program grouped_logits will call into the persistent cache: the call then compiles nothing."""
  import jax
  from jax.sharding import NamedSharding, PartitionSpec
  from dggn_jax import compile_clock
  from dggn_jax.train.steps import data_mesh
  data, graphdef, params, _, _ = setup
  rep = NamedSharding(data_mesh(), PartitionSpec())
  params = jax.device_put(params, rep)  # as training leaves them
  abstract = jax.tree.map(lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype, sharding=rep), params)
  views = data.views
  m, k = 3, 5
  actions = np.random.default_rng(0).normal(0, 0.05, (m, k, 6)).astype(np.float32)
  observe = lambda rows: (preprocess_rgbd(views.rgb[rows, 0], views.depth[rows, 0], views.near, views.far),
                          views.view[rows, 0], views.projection[rows, 0])
  compile_cache()
  compile_clock.install()
  evaluate._JITTED.clear()  # no program of this model in memory: the call must look in the cache
  b0 = compile_clock.seconds(("backend",))
  evaluate.precompile_grouped(graphdef, abstract, m, k, *views.depth.shape[-2:])
  ahead = compile_clock.seconds(("backend",)) - b0
  assert evaluate.call_rows(m, k, m * k) == m
  jax.block_until_ready(observe(np.arange(m)))  # its own small programs, compiled here
  t0 = compile_clock.seconds(("backend",))
  got = evaluate.grouped_logits(graphdef, params, observe, actions, batch=m * k)
  # loaded from the cache: what XLA still compiles is a tiny staging program or two
  assert compile_clock.seconds(("backend",)) - t0 < 0.1 * ahead
  want = np.asarray(apply(graphdef, params, "predict_grouped", *observe(np.arange(m))[:2], actions,
                          observe(np.arange(m))[2]))
  np.testing.assert_allclose(got, want, atol=1e-5)


def test_a_precompiled_shape_quality_program_is_loaded_not_compiled(setup, compile_cache, cache_misses):
  """precompile_shape_quality compiles the program shape_quality calls (the same HLO: uncommitted
  inputs of the views' and voxels' dtypes) into the persistent cache, where the call finds it."""
  import jax
  from jax.sharding import NamedSharding, PartitionSpec
  from dggn_jax.train.steps import data_mesh
  data, graphdef, params, _, _ = setup
  rep = NamedSharding(data_mesh(), PartitionSpec())
  params = jax.device_put(params, rep)  # as training leaves them
  abstract = jax.tree.map(lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype, sharding=rep), params)
  views = data.views
  res = train_worker.TINY.voxel_grid.resolution
  voxels = np.zeros((views.rgb.shape[0], res, res, res), np.uint8)  # as the renders store them
  want = evaluate.shape_quality(graphdef, params, train_worker.TINY, views, voxels, [0, 2], batch=4)
  compile_cache()
  cache_misses.clear()  # (the shape_quality call above compiled without the cache)
  evaluate._JITTED.clear()
  evaluate.precompile_shape_quality(graphdef, abstract, train_worker.TINY, views, voxels, batch=4)
  assert [n for n, _ in cache_misses] == ["jit_run"], cache_misses
  evaluate._JITTED.clear()  # nothing in memory: the call must look in the cache
  cache_misses.clear()
  q = evaluate.shape_quality(graphdef, params, train_worker.TINY, views, voxels, [0, 2], batch=4)
  assert "jit_run" not in [n for n, _ in cache_misses], cache_misses
  assert q == want
