"""``train_stage(model_cfg, train_cfg, data, workdir)``: one training stage, resumable by default.

Writes under ``workdir`` (a run folder, ``layout.run_dir``): ``checkpoints/`` (orbax, with
config.json), ``metrics.jsonl`` (one JSON object per logged step and per validation pass). A run
killed at any point resumes from its last checkpoint and, with the same seed, reaches the same final
state as an uninterrupted run: every step's randomness is ``fold_in(seed key, step)``, the data
never change, and the state is saved whole (parameters, optimiser moments, step).
"""

from __future__ import annotations

import dataclasses
import json
import math
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import NamedSharding, PartitionSpec as P
from tqdm.auto import tqdm

from dggn_jax import layout
from dggn_jax.models import ModelConfig, build
from dggn_jax.train import steps
from dggn_jax.train.checkpoint import BestParams, Checkpointer
from dggn_jax.train.config import BEST_METRICS, TrainConfig

VAL_KEY = 12345


@dataclasses.dataclass
class StageData:
  """What a stage trains on: the renders, and (outcome stage) the labelled grasps, with splits."""
  views: steps.SceneViews
  view_elevations: np.ndarray  # (V,) degrees, the rig's elevation of each view index
  train_scenes: np.ndarray  # (S_train,) indices into views
  val_scenes: np.ndarray
  train_grasps: steps.Grasps | None = None
  val_grasps: steps.Grasps | None = None
  voxels: np.ndarray | None = None  # (S, R, R, R) true grids of the scenes (the oracle trains on them)


class NonFiniteLoss(FloatingPointError):
  pass


def _allowed_views(data: StageData, cfg: TrainConfig) -> jax.Array:
  idx = np.nonzero(np.isin(np.round(data.view_elevations), np.round(cfg.train_elevations)))[0]
  need = cfg.views_per_scene if cfg.stage == "shape" else 1
  if len(idx) < need:
    raise ValueError(f"only {len(idx)} views at elevations {cfg.train_elevations}; need {need} per scene")
  return jnp.asarray(idx, jnp.int32)


def make_sampler(data: StageData, cfg: TrainConfig, split: str, batch: int, views_data=None):
  """The on-device batch sampler of a split and its inputs: ``sample(key, inputs) -> batch``.
  ``views_data``: the views to sample from, if already on the device (default ``data.views``).

  The scene, view and grasp arrays are the sampler's inputs (pass them to the jitted step as an
  argument), not constants it closes over: closed over, XLA embeds them in the program and, on the
  GPU, constant-folds the balanced draw's cumulative sum over every grasp (seconds per pass at
  paper scale) and a new dataset means a new program.
  """
  views = _allowed_views(data, cfg)
  if cfg.stage == "shape":
    scenes = jnp.asarray(data.train_scenes if split == "train" else data.val_scenes, jnp.int32)
    if scenes.shape[0] == 0:
      raise ValueError(f"no {split} scenes to {'train' if split == 'train' else 'validate'} the shape network "
                       f"on: the object set has no {split} objects (`dggn objects list` shows the splits; "
                       f"`dggn objects import ... --split {split}` adds some)")
    k = cfg.views_per_scene
    return (lambda key, d: steps.sample_shape_batch(key, d["data"], d["scenes"], d["views"], batch, k),
            {"data": data.views if views_data is None else views_data, "scenes": scenes, "views": views})
  grasps = data.train_grasps if split == "train" else data.val_grasps
  if grasps is None or grasps.label.shape[0] == 0:
    raise ValueError(f"no {split} grasps to {'train' if split == 'train' else 'validate'} the outcome network "
                     f"on: label the {split} scenes (`dggn label`), or the object set has no {split} objects")
  # Validation grasps are the validation objects' balanced sets, built like the test sets: drawn
  # uniformly, not reweighted.
  balanced = cfg.balanced_batches and split == "train"
  inputs = {"data": data.views if views_data is None else views_data,
            "grasps": jax.tree.map(jnp.asarray, grasps), "views": views}
  if cfg.true_geometry:
    if data.voxels is None:
      raise ValueError("true_geometry (the oracle) trains on the scenes' true voxels: load the stage data "
                       "with its voxels")
    inputs["voxels"] = jnp.asarray(data.voxels)
  return (lambda key, d: steps.sample_outcome_batch(key, d["data"], d["grasps"], d["views"], batch, balanced,
                                                    d.get("voxels")), inputs)


# Keys that may change between a run and its resumption (a longer schedule, other logging).
SCHEDULE_KEYS = ("steps", "eval_every", "val_batches", "checkpoint_every", "log_every",
                 "time_budget_s", "keep_best")


def _identity(cfg: TrainConfig) -> dict:
  """The training config minus its schedule: what a checkpoint must match to be resumed."""
  return {k: v for k, v in cfg.to_dict().items() if k not in SCHEDULE_KEYS}


def _to_host(tree) -> dict:
  return {k: float(v) for k, v in jax.device_get(tree).items()}


def trainable_part(model_cfg: ModelConfig, cfg: TrainConfig) -> str | None:
  """Top-level parameter group a stage updates ("shape", "outcome"), or None for all of them."""
  if cfg.stage == "shape":
    if not model_cfg.use_geometry:
      raise ValueError("the baseline has no shape network to pre-train (use_geometry=False)")
    return "shape"
  return "outcome" if (cfg.freeze_shape and model_cfg.use_geometry) else None


def _validate(evaluate, params, batches) -> dict:
  """Mean of the evaluation metrics over the fixed validation batches."""
  vals = [_to_host(evaluate(params, b)) for b in batches]
  return {k: float(np.mean([v[k] for v in vals])) for k in vals[0]}


class _Best:
  """The best validation pass so far of a ``keep_best`` run: its value, step and (if made in this
  call) a copy of its parameters (the train step donates the state's buffers)."""

  def __init__(self, cfg: TrainConfig, keeper: BestParams, start: int, resuming: bool):
    self.metric, self.keeper = cfg.keep_best, keeper
    self.higher = BEST_METRICS[cfg.stage][cfg.keep_best]
    self.value = self.step = self.params = None
    self.unsaved = False
    sel = keeper.selection() if resuming else None
    if sel is not None and sel["metric"] == self.metric and sel["step"] <= start:
      self.value, self.step = sel["value"], sel["step"]  # its parameters stay on disk until asked
    elif sel is not None:  # another metric, or saved after the checkpoint this run resumes from
      print(f"train {cfg.stage}: the kept parameters in {keeper.directory} ({sel['metric']}, step "
            f"{sel['step']}) do not fit this run (keep_best={self.metric!r}, resuming at step "
            f"{start}); selecting anew from step {start}", flush=True)

  def offer(self, step: int, metrics: dict, params) -> None:
    v = float(metrics[self.metric])
    if self.value is None or (v > self.value if self.higher else v < self.value):
      self.value, self.step, self.unsaved = v, step, True
      self.params = jax.tree.map(lambda x: jnp.array(x, copy=True), params)

  def save(self) -> None:
    if self.unsaved:
      self.keeper.save(self.step, self.params, self.metric, self.value)
      self.unsaved = False

  def get_params(self, like):
    return self.params if self.params is not None else self.keeper.restore(like)

  def info(self) -> dict:
    return {"metric": self.metric, "value": self.value, "step": self.step}


class _Programs:
  """What a stage runs, made the same way for training (``train_stage``) and for compiling ahead
  (``precompile_stage``): the optimiser, the jitted train step, validation sampler and evaluation,
  and the samplers' inputs (``views_data`` is their views; not yet placed on the mesh)."""

  def __init__(self, graphdef, model_cfg: ModelConfig, cfg: TrainConfig, data: StageData, params,
               views_data, mesh):
    self.tx = steps.make_optimizer(cfg, params, trainable_part(model_cfg, cfg))
    sample, self.inputs = make_sampler(data, cfg, "train", cfg.batch_size, views_data)
    self.step = steps.make_train_step(graphdef, model_cfg, cfg, self.tx, sample, mesh)
    self.evaluate = steps.make_eval_fn(graphdef, model_cfg, cfg)
    val_sample, self.val_inputs = make_sampler(data, cfg, "val", cfg.batch_size, views_data)
    self.val_sample = jax.jit(val_sample)


def precompile_stage(model_cfg: ModelConfig, cfg: TrainConfig, data: StageData) -> int:
  """Compile the programs ``train_stage`` will run for this stage (train step, validation sampler,
  evaluation) from shapes alone, into JAX's persistent compilation cache, without running them or
  placing any data on the device (the training inputs' few small index arrays aside): the stage
  then loads them instead of compiling (an outcome stage's cold compile is tens of seconds on a
  GPU, out of a training budget of a minute). Only useful with the persistent cache on (``jax_compilation_cache_dir``).

  The shapes carry the shardings ``train_stage`` gives the real arrays (the state and the inputs
  replicated over the data mesh, the keys uncommitted): they are part of the program. Returns
  the number of programs compiled.
  """
  mesh = steps.data_mesh()
  replicated = NamedSharding(mesh, P())

  def like(tree, sharding=replicated):
    return jax.tree.map(lambda x: jax.ShapeDtypeStruct(
        x.shape, jax.dtypes.canonicalize_dtype(x.dtype), sharding=sharding,
        weak_type=bool(getattr(x, "weak_type", False))), tree)

  graphdef, params = build(model_cfg, cfg.seed, abstract=True)
  progs = _Programs(graphdef, model_cfg, cfg, data, params, like(data.views), mesh)
  state = like(jax.eval_shape(lambda p: steps.init_state(p, progs.tx), params))
  key = jax.ShapeDtypeStruct((2,), jnp.uint32)
  progs.step.lower(state, key, like(progs.inputs)).compile()
  val = progs.val_sample.lower(key, like(progs.val_inputs)).compile()
  batch = jax.tree.map(lambda x, s: jax.ShapeDtypeStruct(x.shape, x.dtype, sharding=s, weak_type=x.weak_type),
                       jax.eval_shape(progs.val_sample, key, like(progs.val_inputs)), val.output_shardings)
  progs.evaluate.lower(state.params, batch).compile()
  return 3


def train_stage(model_cfg: ModelConfig, cfg: TrainConfig, data: StageData, workdir: str | Path, *,
                init_params: dict | None = None, resume: bool = True, progress: bool = True,
                stop_after: int | None = None, should_stop=None, initial: tuple | None = None,
                on_compiled=None) -> dict:
  """Train one stage; returns the final validation metrics (and ``params`` under key "params").

  ``should_stop``: a function polled at logged steps; when it returns True the run checkpoints and
  returns as if its time budget were spent (a pipeline stops a stage that trains beside another).

  ``init_params``: parameters to start from (e.g. a pre-trained shape network, for stage 2).
  ``stop_after``: leave after this many steps of this call (for tests of resumption).
  ``initial``: ``build(model_cfg, cfg.seed)`` made ahead (its ~75 initialiser programs compile for
  10-20 s; a pipeline builds them while earlier stages run); used unless the run resumes.
  ``on_compiled``: called once, when the first step of this call has compiled and been launched
  (a pipeline then compiles later stages' programs beside the training; ``precompile_stage``).

  With ``cfg.keep_best`` the returned ``params`` are those of the best validation pass (under
  ``layout.best_dir(workdir)``; which one: key "best"), the metrics still the last pass's.
  """
  workdir = Path(workdir)
  workdir.mkdir(parents=True, exist_ok=True)
  mesh = steps.data_mesh()
  ndev = mesh.devices.size
  if cfg.batch_size % ndev:
    raise ValueError(f"batch_size {cfg.batch_size} must be a multiple of the {ndev} devices")
  # A shape-stage checkpoint is keyed without use_geometry and the outcome network's input options
  # (they change no parameter): a camera-frame or gripper-drawn run uses the same shape network.
  keyed = model_cfg.shape_part() if cfg.stage == "shape" else model_cfg
  ckpt = Checkpointer(layout.checkpoints_dir(workdir), {"model": keyed.to_dict(), "train": _identity(cfg)})
  resuming = resume and ckpt.latest_step() is not None
  keeper = BestParams(layout.best_dir(workdir))
  # Starting over, or no longer selecting: an earlier call's pick is void (a run's best/ exists
  # only while its last call selected, so load_params needs no config to know whether to use it).
  if (not resuming or cfg.keep_best is None) and keeper.directory.exists():
    import shutil
    shutil.rmtree(keeper.directory)
  # a resumed run restores every parameter: it needs their shapes, not an initialisation
  graphdef, params = initial if initial is not None and not resuming else \
      build(model_cfg, cfg.seed, abstract=resuming)
  if init_params is not None and not resuming:
    # copies: the train step donates its state, and the caller keeps using init_params
    params = jax.tree.map(lambda a, b: jnp.array(b, a.dtype, copy=True), params, init_params)
  replicated = NamedSharding(mesh, P())
  views_data = jax.device_put(data.views, replicated)  # once: both samplers' inputs share it
  progs = _Programs(graphdef, model_cfg, cfg, data, params, views_data, mesh)
  tx, step_fn, evaluate, val_sample = progs.tx, progs.step, progs.evaluate, progs.val_sample
  if resuming:
    state = ckpt.restore(steps.abstract_state(params, tx, replicated))
  else:
    state = jax.device_put(steps.init_state(params, tx), replicated)
  start = int(state.step)
  inputs, val_inputs = jax.device_put((progs.inputs, progs.val_inputs), replicated)
  val_batches = [val_sample(jax.random.PRNGKey(VAL_KEY + i), val_inputs) for i in range(cfg.val_batches)]
  best = _Best(cfg, keeper, start, resuming) if cfg.keep_best else None
  key = jax.random.PRNGKey(cfg.seed)
  log = open(workdir / "metrics.jsonl", "a")
  last_val: dict = {}
  end = cfg.steps if stop_after is None else min(cfg.steps, start + stop_after)
  bar = tqdm(total=cfg.steps, initial=start, desc=f"train {cfg.stage}", disable=not progress,
             dynamic_ncols=True)
  t_last, n_last = time.perf_counter(), start
  deadline = None if cfg.time_budget_s is None else time.perf_counter() + float(cfg.time_budget_s)
  out_of_time = late = False
  try:
    step = start
    while step < end:
      new_state, metrics = step_fn(state, key, inputs)
      if on_compiled is not None and step == start:  # the step's program is compiled (it runs on)
        on_compiled()
      step += 1
      saving = step % cfg.checkpoint_every == 0 or step == end
      if step % cfg.log_every == 0 or saving:  # never checkpoint an unchecked state
        m = _to_host(metrics)  # waits for the step: the clock below is the device's, not dispatch's
        if not all(math.isfinite(v) for v in m.values()):
          good = ckpt.latest_step()
          raise NonFiniteLoss(f"non-finite {', '.join(k for k, v in m.items() if not math.isfinite(v))} at "
                              f"step {step}; the last good checkpoint (step {good}) is kept in "
                              f"{ckpt.directory}. Lower the learning rate or check the data.")
        now = time.perf_counter()
        late = deadline is not None and now > deadline
        if step < end and (late or should_stop is not None and should_stop()):  # at logged steps only
          out_of_time, end, saving = True, step, True
        m.update(step=step, split="train", samples_per_s=(step - n_last) * cfg.batch_size / (now - t_last))
        t_last, n_last = now, step
        log.write(json.dumps(m) + "\n")
        log.flush()
        bar.set_postfix(loss=f"{m['loss']:.4f}", refresh=False)
      state = new_state
      bar.update(1)
      if step % cfg.eval_every == 0 or step == cfg.steps or out_of_time and step == end:
        last_val = _validate(evaluate, state.params, val_batches)
        log.write(json.dumps(dict(last_val, step=step, split="val")) + "\n")
        log.flush()
        if best is not None:
          best.offer(step, last_val, state.params)
      if saving:
        if best is not None:  # first, so that a resumed run never lacks the pick it resumes with
          best.save()
        ckpt.save(step, state)
  finally:
    bar.close()
    log.close()
    ckpt.close()
    keeper.close()
  if not last_val:
    last_val = _validate(evaluate, state.params, val_batches)
  if out_of_time:
    why = f"time budget of {cfg.time_budget_s:g} s reached" if late else "stopped"
    print(f"train {cfg.stage}: {why} at step {int(state.step)} of {cfg.steps}; a later call resumes "
          "from there", flush=True)
  out = dict(last_val, step=int(state.step), params=state.params, out_of_time=out_of_time)
  if best is not None and best.step is not None:
    out.update(params=best.get_params(state.params), best=best.info())
  keeper.close()
  return out
