"""Planning evaluation pieces: search set-up from evaluation shards, tables, grouped scoring."""

from __future__ import annotations

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from dggn_jax import geometry as geometry_lib, plan, plan_eval, report
from dggn_jax.models import ModelConfig, build
from dggn_jax.models.networks import apply
from dggn_jax.rig import DEFAULT_RIG

ANGLES = DEFAULT_RIG.view_angles_deg()


def _shard(labels, seeds):
  n = len(labels)
  return {"label": np.asarray(labels, np.uint8), "valid": np.ones(n, bool),
          "seed_index": np.asarray(seeds, np.int32), "action": np.arange(n * 6, dtype=np.float32).reshape(n, 6)}


def test_searches_start_from_failures_and_cycle_azimuths():
  shards = [_shard([1, 0, 0, 1, 0, 1], [0, 0, 0, 1, 1, 1]), _shard([1, 1], [0, 0])]
  s = plan_eval.make_searches(shards, ANGLES, repeats=3, elevation=30.0)
  assert len(s.scene) == 6 and set(s.scene) == {0}  # scene 1 has no failure to start from
  failed_rows = {1, 2, 4}
  starts = {int(a[0]) // 6 for a in s.initial_action}
  assert starts <= failed_rows
  assert np.all(ANGLES[s.view, 1] == 30.0)
  assert len(set(ANGLES[s.view[:3], 0])) == 3  # repeats of one seed see different azimuths
  one = plan_eval.make_searches(shards, ANGLES, repeats=2, elevation=30.0, max_seeds_per_scene=1)
  assert set(one.seed) == {0}


def test_searches_bad_input():
  with pytest.raises(ValueError, match="elevation"):
    plan_eval.make_searches([_shard([0], [0])], ANGLES, repeats=1, elevation=20.0)
  with pytest.raises(ValueError, match="no failed grasps"):
    plan_eval.make_searches([_shard([1], [0])], ANGLES, repeats=1, elevation=15.0)
  with pytest.raises(ValueError, match="repeats"):
    plan_eval.make_searches([_shard([0], [0])], ANGLES, repeats=0, elevation=15.0)


def test_success_table_and_relative_improvement():
  res = plan.PlanResult(success=np.array([True, False, True, True]), first_success_step=np.array([0, -1, 2, 1]),
                        actions=None, outcomes=None, num_steps=3, final_state=None)
  s = plan_eval.Searches(scene=np.array([0, 0, 1, 1]), view=np.zeros(4, int), seed=np.zeros(4, int),
                         initial_action=np.zeros((4, 6)))
  row = plan_eval.success_table(res, s, ["mug", "bowl"])
  assert row["mug"] == 50.0 and row["bowl"] == 100.0 and row["all"] == 75.0
  assert row["mean_steps_to_success"] == pytest.approx(2.0)
  rel = plan_eval.relative_improvement({"all": 60.0, "mug": 50.0, "searches": 4}, {"all": 50.0, "mug": 0.0})
  assert rel == {"all": pytest.approx(20.0), "mug": None}


@pytest.mark.parametrize("geometry,pregrasp", [(True, "scene"), (False, "scene"), (True, "gripper")])
def test_grouped_prediction_equals_repeated_rows(geometry, pregrasp):
  cfg = ModelConfig(use_geometry=geometry, image_size=32, identity_dim=16, shape_widths=(8, 8),
                    decoder_widths=(8, 8, 4), state_widths=(8, 8), state_dim=16, local_widths=(8,),
                    local_dim=8, hidden_dim=16, num_samples=8, pregrasp=pregrasp)
  graphdef, params = build(cfg)
  k = jax.random.split(jax.random.PRNGKey(0), 3)
  m, n = 2, 3
  rgbd = jax.random.uniform(k[0], (m, 32, 32, 4))
  view = jnp.tile(jnp.eye(4), (m, 1, 1)).at[:, 2, 3].set(-0.4)
  acts = jnp.concatenate([jax.random.normal(k[1], (m, n, 3)) * 0.05 + jnp.array([0, 0, 0.1]),
                          jax.random.normal(k[2], (m, n, 3)) * 0.3], -1)
  proj = jnp.tile(geometry_lib.perspective(1.0, 1.0, 0.1, 0.8), (m, 1, 1))
  grouped = apply(graphdef, params, "predict_grouped", rgbd, view, acts, proj)
  flat = apply(graphdef, params, "predict", jnp.repeat(rgbd, n, 0), jnp.repeat(view, n, 0), acts.reshape(-1, 6),
               jnp.repeat(proj, n, 0))
  assert grouped.shape == (m, n)
  np.testing.assert_allclose(np.asarray(grouped).ravel(), np.asarray(flat), rtol=1e-4, atol=1e-5)


def _tiny_model(pregrasp="gripper"):
  cfg = ModelConfig(use_geometry=True, image_size=32, identity_dim=16, shape_widths=(8, 8),
                    decoder_widths=(8, 8, 4), state_widths=(8, 8), state_dim=16, local_widths=(8,),
                    local_dim=8, hidden_dim=16, num_samples=8, pregrasp=pregrasp)
  return build(cfg)


SCORE_RTOL, SCORE_ATOL = 1e-4, 1e-5  # float32 logits of one network at two batch shapes


def test_score_fn_in_small_calls_equals_one_call():
  """Scoring a step's candidates in calls of `batch` (the last one padded) changes no number."""
  from dggn_jax.train.steps import SceneViews
  graphdef, params = _tiny_model()
  rng = np.random.default_rng(0)
  s_, v_ = 3, 2
  view = np.tile(np.eye(4, dtype=np.float32), (s_, v_, 1, 1))
  view[..., 2, 3] = -0.4
  views = SceneViews(rgb=rng.integers(0, 255, (s_, v_, 32, 32, 3), np.uint8),
                     depth=rng.uniform(0.2, 0.8, (s_, v_, 32, 32)).astype(np.float32),
                     mask=np.ones((s_, v_, 32, 32), np.uint8), view=view,
                     projection=np.tile(np.asarray(geometry_lib.perspective(1.0, 1.0, 0.1, 0.8)), (s_, v_, 1, 1)),
                     near=0.1, far=0.8)
  m, k = 7, 5
  searches = plan_eval.Searches(scene=rng.integers(0, s_, m), view=rng.integers(0, v_, m),
                                seed=np.zeros(m, int), initial_action=np.zeros((m, 6)))
  cands = np.concatenate([rng.normal(0, 0.05, (m * k, 3)) + [0, 0, 0.1], rng.normal(0, 0.3, (m * k, 3))], -1)
  one = plan_eval.make_score_fn(graphdef, params, views, searches, k, batch=m * k)(cands)
  small = plan_eval.make_score_fn(graphdef, params, views, searches, k, batch=2 * k)(cands)  # 4 calls, 1 padded
  tiny = plan_eval.make_score_fn(graphdef, params, views, searches, k, batch=1)(cands)  # 1 search a call
  assert one.shape == (m * k,)
  np.testing.assert_allclose(small, one, rtol=SCORE_RTOL, atol=SCORE_ATOL)
  np.testing.assert_allclose(tiny, one, rtol=SCORE_RTOL, atol=SCORE_ATOL)


def test_report_tables_bold_the_better_model():
  outcome = {"dggn": {"15.0": {"mug": 80.0, "all": 70.0}}, "baseline": {"15.0": {"mug": 60.0, "all": 75.0}}}
  md = report.outcome_markdown(outcome, [15.0], "Table I")
  assert "| DGGN (15) | **80.00** | 70.00 |" in md
  assert "| baseline CNN (15) | 60.00 | **75.00** |" in md
  assert "random guess" in md
  times = report.times_markdown({"render": {"seconds": 2.0}, "label": {"seconds": 3.5}})
  assert "**5.5**" in times


def test_report_training_table_says_which_parameters_the_later_stages_used():
  md = "\n".join(report.training_markdown({
      "train_shape": {"step": 400, "loss": 0.5, "out_of_time": False},
      "train_dggn": {"step": 3200, "loss": 1.78, "accuracy": 0.66, "out_of_time": True,
                     "best": {"metric": "accuracy", "value": 0.7109, "step": 750}},
      "render": {"seconds": 2.0}}))
  assert "| shape network | 400 | loss 0.500 | step 400 (the last) |" in md
  assert "| DGGN outcome | 3200 (time budget) | loss 1.780, accuracy 0.660 | step 750 (best accuracy 0.711) |" in md
  assert "baseline" not in md
  assert report.training_markdown({"render": {"seconds": 2.0}}) == []


def test_report_columns_are_the_categories_generated_first_then_a_users_own():
  outcome = {m: {"15.0": {"drill": 55.0, "mug": 60.0, "bottle": 52.0, "all": 56.0}} for m in ("dggn", "baseline")}
  assert "| method / category | bottle | mug | drill | all |" in report.outcome_markdown(outcome, [15.0], "T")
  # A planning row also carries its counts and time: they are not category columns.
  row = {"drill": 50.0, "cup": 25.0, "all": 40.0, "searches": 10, "mean_steps_to_success": 3.0, "seconds": 7.5}
  base = {**row, "drill": 25.0}
  md = report.planning_markdown({"cem": {"dggn": row, "baseline": base,
                                         "relative_improvement": plan_eval.relative_improvement(row, base)}})
  assert "| method / category | cup | drill | all | searches x seeds | 95 % interval (all) |" in md
  assert "| rel. improvement (%) | (n < 100) | (n < 100) | (n < 100) |" in md  # 10 searches: not printed
  assert set(plan_eval.relative_improvement(row, base)) == {"cup", "drill", "all"}


def test_stage_times_add_up_over_resumed_and_interrupted_calls(tmp_path, monkeypatch):
  from dggn_jax import pipeline
  from dggn_jax.recipe import load_recipe
  pipe = pipeline.Pipeline(load_recipe("quickstart"), tmp_path, progress=False)
  clock = iter([0.0, 7.0, 10.0, 12.0, 20.0, 21.0])  # (start, end) of three calls of one stage
  monkeypatch.setattr(pipeline.time, "perf_counter", lambda: next(clock))

  def killed():
    raise KeyboardInterrupt("signal 15")
  monkeypatch.setattr(pipe, "stage_objects", killed, raising=False)
  with pytest.raises(KeyboardInterrupt):
    pipe.run(["objects"])
  monkeypatch.setattr(pipe, "stage_objects", lambda: {"objects": 3}, raising=False)
  pipe.run(["objects"])
  pipe.run(["objects"])
  rec = json.loads((tmp_path / "stages.json").read_text())["objects"]
  assert rec["seconds"] == 1.0 and rec["seconds_all_calls"] == 10.0 and rec["objects"] == 3
  assert [c["completed"] for c in rec["calls"]] == [False, True, True]
  md = report.times_markdown({"objects": rec, "render": {"seconds": 4.0}})
  assert "| objects | 1.0 | - | 10.0 | 3 (1) |" in md and "**14.0**" in md
