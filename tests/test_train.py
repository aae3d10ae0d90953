"""Training: resume after SIGKILL reaches the same state, 1 vs 4 devices, NaN stop, config guard."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import jax
import numpy as np
import pytest

from dggn_jax.train import TrainConfig, train_stage
from dggn_jax.train.checkpoint import Checkpointer

sys.path.insert(0, str(Path(__file__).parent))
import train_worker  # noqa: E402

WORKER = str(Path(__file__).parent / "train_worker.py")


def _leaves(params):
  return [np.asarray(x) for x in jax.tree.leaves(params)]


@pytest.mark.slow
def test_sigkill_then_resume_equals_uninterrupted(tmp_path):
  data = train_worker.data()
  full = train_stage(train_worker.TINY, train_worker.config(8), data, tmp_path / "full", progress=False)
  killed = tmp_path / "killed"
  proc = subprocess.Popen([sys.executable, WORKER, str(killed), "8"], stdout=subprocess.DEVNULL,
                          stderr=subprocess.DEVNULL)
  deadline = time.time() + 480  # generous: under xdist another heavy file shares the 2 cores
  while time.time() < deadline and proc.poll() is None:
    steps = [int(p.name) for p in (killed / "checkpoints").glob("[0-9]*") if p.name.isdigit()]
    if steps and max(steps) >= 4:
      break
    time.sleep(0.2)
  assert proc.poll() is None, "the worker finished before it could be killed"
  os.kill(proc.pid, signal.SIGKILL)
  proc.wait()
  from dggn_jax.train.loop import _identity
  ckpt = Checkpointer(killed / "checkpoints", {"model": train_worker.TINY.shape_part().to_dict(),
                                               "train": _identity(train_worker.config(8))})
  assert 4 <= ckpt.latest_step() < 8
  ckpt.close()
  resumed = train_stage(train_worker.TINY, train_worker.config(8), data, killed, progress=False)
  assert resumed["step"] == full["step"] == 8
  for a, b in zip(_leaves(resumed["params"]), _leaves(full["params"])):
    np.testing.assert_allclose(a, b, rtol=1e-6, atol=1e-7)
  assert resumed["loss"] == pytest.approx(full["loss"], rel=1e-6)


@pytest.mark.slow
def test_one_step_on_four_devices_equals_one_device(tmp_path):
  outs = []
  for n in (1, 4):
    env = dict(os.environ, XLA_FLAGS=f"--xla_force_host_platform_device_count={n}", JAX_PLATFORMS="cpu")
    out = tmp_path / f"params{n}.npz"
    subprocess.run([sys.executable, WORKER, str(tmp_path / f"run{n}"), "1", "--one-step-out", str(out)],
                   env=env, check=True, capture_output=True)
    with np.load(out) as z:
      outs.append([z[k] for k in sorted(z.files, key=lambda s: int(s.split("_")[1]))])
  for a, b in zip(*outs):
    np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-6)


def test_nan_stops_loudly_and_keeps_no_bad_checkpoint(tmp_path):
  data = train_worker.data()
  data.views = data.views.replace(depth=data.views.depth.at[:].set(np.nan))
  with pytest.raises(FloatingPointError, match="non-finite .*step 1"):
    train_stage(train_worker.TINY, train_worker.config(4), data, tmp_path, progress=False)
  assert not [p for p in (tmp_path / "checkpoints").glob("[0-9]*")]


def test_other_config_and_corrupt_checkpoint_are_clear_errors(tmp_path):
  data = train_worker.data()
  train_stage(train_worker.TINY, train_worker.config(2), data, tmp_path, progress=False)
  other = TrainConfig(**dict(train_worker.config(2).to_dict(), learning_rate=5e-4))
  with pytest.raises(ValueError, match="another config.*learning_rate"):
    train_stage(train_worker.TINY, other, data, tmp_path, progress=False)
  for f in (tmp_path / "checkpoints" / "2").rglob("*"):
    if f.is_file():
      f.write_bytes(b"garbage")
  with pytest.raises(ValueError, match="unreadable"):
    train_stage(train_worker.TINY, train_worker.config(4), data, tmp_path, progress=False)


def test_outcome_checkpoints_key_the_action_frame_and_shape_checkpoints_do_not(tmp_path):
  """A shape network trained for world-frame actions resumes and loads for a camera-frame model
  (or one that does not draw the gripper); an outcome network does not (that would score it with
  features it was not trained on)."""
  import dataclasses
  from dggn_jax.train.cli import load_params
  data = train_worker.data()
  cam = dataclasses.replace(train_worker.TINY, action_frame="camera")
  shape_dir = tmp_path / "shape"
  train_stage(train_worker.TINY, train_worker.config(2), data, shape_dir, progress=False)
  assert train_stage(cam, train_worker.config(2), data, shape_dir, progress=False)["step"] == 2  # resumed
  load_params(shape_dir, cam)
  base = dataclasses.replace(train_worker.TINY, use_geometry=False)
  outcome = TrainConfig(**dict(train_worker.config(2).to_dict(), stage="outcome"))
  train_stage(base, outcome, data, tmp_path / "outcome", progress=False)
  load_params(tmp_path / "outcome", base)
  base_cam = dataclasses.replace(base, action_frame="camera")
  with pytest.raises(ValueError, match="another model config.*action_frame"):
    load_params(tmp_path / "outcome", base_cam)
  with pytest.raises(ValueError, match="another config.*action_frame"):
    train_stage(base_cam, outcome, data, tmp_path / "outcome", progress=False)
  with pytest.raises(ValueError, match="another model config.*pregrasp"):  # what the state encoder saw
    load_params(tmp_path / "outcome", dataclasses.replace(base, pregrasp="scene"))
  load_params(shape_dir, dataclasses.replace(train_worker.TINY, pregrasp="scene"))  # shape: either


def test_balanced_outcome_batches_draw_both_classes_equally():
  """10 % successes in the labels: balanced batches are ~50 % successes, plain ones ~10 %."""
  import jax.numpy as jnp
  from dggn_jax.train import steps
  data = train_worker.data()
  g = data.train_grasps
  n = int(g.label.shape[0])
  label = (jnp.arange(n) % 10 == 0).astype(jnp.float32)
  g = g.replace(label=label)
  views = jnp.arange(data.views.rgb.shape[1])
  frac = lambda balanced: float(jnp.mean(steps.sample_outcome_batch(
      jax.random.PRNGKey(0), data.views, g, views, 4096, balanced)["label"]))
  assert abs(frac(True) - 0.5) < 0.03 and abs(frac(False) - 0.1) < 0.03
  one_class = g.replace(label=jnp.zeros(n))
  out = steps.sample_outcome_batch(jax.random.PRNGKey(1), data.views, one_class, views, 64, True)
  assert out["label"].shape == (64,) and float(out["label"].sum()) == 0


def test_time_budget_stops_checkpointed_and_resumes_to_the_same_state(tmp_path):
  data = train_worker.data()
  cfg = train_worker.config(3)
  full = train_stage(train_worker.TINY, cfg, data, tmp_path / "full", progress=False)
  tight = TrainConfig(**dict(cfg.to_dict(), time_budget_s=1e-6))  # past the budget after step 1
  first = train_stage(train_worker.TINY, tight, data, tmp_path / "cut", progress=False)
  assert first["out_of_time"] and first["step"] == 1 and "loss" in first
  again = train_stage(train_worker.TINY, cfg, data, tmp_path / "cut", progress=False)
  assert not again["out_of_time"] and again["step"] == 3
  for a, b in zip(_leaves(again["params"]), _leaves(full["params"])):
    np.testing.assert_allclose(a, b, rtol=1e-6, atol=1e-7)
  # Asked to stop (a pipeline stage training beside another that failed): the same checkpointed exit.
  stopped = train_stage(train_worker.TINY, cfg, data, tmp_path / "stop", progress=False, should_stop=lambda: True)
  assert stopped["out_of_time"] and stopped["step"] == 1
  resumed = train_stage(train_worker.TINY, cfg, data, tmp_path / "stop", progress=False)
  assert resumed["step"] == 3
  for a, b in zip(_leaves(resumed["params"]), _leaves(full["params"])):
    np.testing.assert_allclose(a, b, rtol=1e-6, atol=1e-7)
  with pytest.raises(ValueError, match="time_budget_s must be positive"):
    TrainConfig(time_budget_s=0)


def _val_passes(run):
  rows = [json.loads(line) for line in open(run / "metrics.jsonl")]
  return [r for r in rows if r["split"] == "val"]


def test_keep_best_returns_and_loads_the_best_validation_pass_and_resumes_to_the_same_pick(tmp_path):
  from dggn_jax.train.cli import load_params
  data = train_worker.data()
  # A learning rate this high makes the validation loss rise after the first steps.
  cfg = TrainConfig(**dict(train_worker.config(8).to_dict(), eval_every=1, learning_rate=0.3,
                           keep_best="loss"))
  out = train_stage(train_worker.TINY, cfg, data, tmp_path / "run", progress=False)
  passes = _val_passes(tmp_path / "run")
  assert [p["step"] for p in passes] == list(range(1, 9))
  pick = min(passes, key=lambda p: p["loss"])
  assert pick["step"] < 8, "the test needs a best pass before the last one"
  assert out["best"] == {"metric": "loss", "value": pytest.approx(pick["loss"]), "step": pick["step"]}
  assert out["step"] == 8 and out["loss"] == pytest.approx(passes[-1]["loss"])  # the last pass's
  # The state after pick["step"] steps (a shorter run of the same seed) is what was kept ...
  short = train_stage(train_worker.TINY, TrainConfig(**dict(cfg.to_dict(), steps=pick["step"],
                                                            keep_best=None)),
                      data, tmp_path / "short", progress=False)
  assert not (tmp_path / "short" / "best").exists()
  for a, b in zip(_leaves(out["params"]), _leaves(short["params"])):
    np.testing.assert_allclose(a, b, rtol=1e-6, atol=1e-7)
  # ... what later stages load ...
  for a, b in zip(_leaves(load_params(tmp_path / "run", train_worker.TINY)), _leaves(short["params"])):
    np.testing.assert_allclose(a, b, rtol=1e-6, atol=1e-7)
  # ... and what a run cut short and resumed keeps.
  cut = train_stage(train_worker.TINY, cfg, data, tmp_path / "cut", progress=False, stop_after=3)
  assert cut["step"] == 3
  again = train_stage(train_worker.TINY, cfg, data, tmp_path / "cut", progress=False)
  assert again["best"] == out["best"]
  for a, b in zip(_leaves(again["params"]), _leaves(out["params"])):
    np.testing.assert_allclose(a, b, rtol=1e-6, atol=1e-7)
  # Resumed without selection, the run's pick is dropped: later stages use its final state.
  final = train_stage(train_worker.TINY, TrainConfig(**dict(cfg.to_dict(), keep_best=None)), data,
                      tmp_path / "cut", progress=False)
  assert "best" not in final and not (tmp_path / "cut" / "best").exists()
  for a, b in zip(_leaves(load_params(tmp_path / "cut", train_worker.TINY)), _leaves(final["params"])):
    np.testing.assert_allclose(a, b, rtol=1e-6, atol=1e-7)


def test_keep_best_names_a_metric_of_its_stage():
  with pytest.raises(ValueError, match=r"keep_best must be one of \['loss'\] for the shape stage"):
    TrainConfig(stage="shape", keep_best="accuracy")
  with pytest.raises(ValueError, match="keep_best must be one of"):
    TrainConfig(stage="outcome", keep_best="auc")
  assert TrainConfig(stage="outcome", keep_best="accuracy").keep_best == "accuracy"
  with pytest.raises(ValueError, match="val_batches must be >= 1"):
    TrainConfig(val_batches=0)


def test_a_training_config_refuses_rates_clips_and_weights_that_would_train_nothing():
  inf, nan = float("inf"), float("nan")
  for bad, match in (({"learning_rate": inf}, "learning_rate must be positive and finite, got inf"),
                     ({"learning_rate": nan}, "learning_rate"), ({"learning_rate": 0.0}, "learning_rate"),
                     ({"grad_clip": 0.0}, "grad_clip .* must be positive and finite"), ({"grad_clip": inf}, "grad_clip"),
                     ({"lambda_depth": -0.5}, r"lambda_depth \(a loss weight\) must be finite and >= 0"),
                     ({"lambda_mask": nan}, "lambda_mask")):
    with pytest.raises(ValueError, match=match):
      TrainConfig(**bad)
  assert TrainConfig(lambda_depth=0.0).lambda_depth == 0.0  # silhouette-only supervision is a choice


def test_a_workdir_without_renders_says_which_command_makes_them(tmp_path):
  from dggn_jax.train.datasets import load_stage_data
  with pytest.raises(FileNotFoundError, match="no scenes at .*scenes.json: render them first .*dggn render"):
    load_stage_data(tmp_path)


@pytest.mark.parametrize("stage", ["shape", "outcome"])
def test_a_precompiled_stage_loads_its_programs_and_trains_the_same(tmp_path, compile_cache, cache_misses,
                                                                   stage):
  """precompile_stage compiles, from shapes alone, the very programs train_stage runs (the same
  HLO, shardings included), into the persistent cache: the stage then finds its train step,
  validation sampler and evaluation there instead of compiling them, and trains to the same state."""
  import dataclasses

  from dggn_jax.train.loop import precompile_stage
  data = train_worker.data()
  cfg = dataclasses.replace(train_worker.config(2), stage=stage)
  model = dataclasses.replace(train_worker.TINY, use_geometry=stage == "shape")
  plain = train_stage(model, cfg, data, tmp_path / "plain", progress=False)  # no cache
  names = ("jit_step", "jit_evaluate", "jit__lambda")  # the train step, evaluation, val sampler
  compile_cache()
  cache_misses.clear()  # (the run above compiled everything, without the cache)
  assert precompile_stage(model, cfg, data) == 3
  missed = [n for n, _ in cache_misses]  # the programs the cache did not hold, compiled then
  assert sorted(n for n in missed if n in names) == sorted(names), missed  # each compiled, ahead
  jax.clear_caches()  # nothing in memory: train_stage must find them on disk
  cache_misses.clear()
  out = train_stage(model, cfg, data, tmp_path / "ahead", progress=False)
  missed = [n for n, _ in cache_misses]
  assert not [n for n in missed if n in names], missed  # found in the cache, not compiled
  for a, b in zip(_leaves(out["params"]), _leaves(plain["params"]), strict=True):
    np.testing.assert_allclose(a, b, rtol=1e-6, atol=1e-7)
