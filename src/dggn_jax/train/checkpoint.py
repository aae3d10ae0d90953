"""Orbax checkpoints, one directory per step, with the configs as JSON beside them.

A model can be rebuilt from the checkpoint directory alone (``config.json`` holds the model and
training configs). Opening a directory made with another config, or a damaged checkpoint, raises a
ValueError that says what differs and what to do.
"""

from __future__ import annotations

import json
from pathlib import Path

import jax
import orbax.checkpoint as ocp

from dggn_jax.io import atomic_write_json, read_json

CONFIG = "config.json"


def config_diff(a: dict, b: dict) -> list[str]:
  """One line "key: a (checkpoint) vs b (now)" per key whose values differ between two config dicts
  (a key one of them lacks shows as absent)."""
  show = lambda d, k: repr(d[k]) if k in d else "absent"  # noqa: E731
  keys = sorted(set(a) | set(b))
  return [f"{k}: {show(a, k)} (checkpoint) vs {show(b, k)} (now)" for k in keys
          if k not in a or k not in b or a[k] != b[k]]


class Checkpointer:
  """Save/restore TrainState pytrees under ``directory`` for one fixed config."""

  def __init__(self, directory: str | Path, config: dict, max_to_keep: int = 2):
    self.directory = Path(directory).absolute()
    self.config = json.loads(json.dumps(config))  # normalise tuples to lists, as stored
    cfg_path = config_file(self.directory)
    if cfg_path.exists():
      stored = read_json(cfg_path)
      if stored != self.config:
        diffs = []
        for part in sorted(set(stored) | set(self.config)):
          a, b = stored.get(part, {}), self.config.get(part, {})
          if part == "model" and isinstance(a, dict) and isinstance(b, dict):
            # a model field a config leaves out holds the value configs had before it existed
            from dggn_jax.models.config import _ADDED_LATER
            a, b = {**_ADDED_LATER, **a}, {**_ADDED_LATER, **b}
          diffs += [f"{part}.{d}" for d in config_diff(a, b)] if isinstance(a, dict) and isinstance(b, dict) \
              else ([f"{part}: differs"] if a != b else [])
        raise ValueError(f"the checkpoint in {self.directory} was made with another config "
                         f"({'; '.join(diffs[:6])}). To continue it, set those fields to the checkpoint's "
                         f"values (recipe [model] or --set model.FIELD=VALUE); else use another workdir, "
                         f"or delete it to start over.")
    self.manager = ocp.CheckpointManager(
        self.directory,
        options=ocp.CheckpointManagerOptions(max_to_keep=max_to_keep, create=True,
                                             enable_async_checkpointing=False))

  def latest_step(self) -> int | None:
    return self.manager.latest_step()

  def save(self, step: int, state) -> None:
    if not has_config(self.directory):
      atomic_write_json(config_file(self.directory), self.config)
    self.manager.save(int(step), args=ocp.args.StandardSave(state), force=True)
    self.manager.wait_until_finished()

  def restore(self, like, step: int | None = None):
    """The state saved at ``step`` (default: latest) with the structure and shardings of ``like``."""
    step = self.latest_step() if step is None else step
    if step is None:
      raise FileNotFoundError(f"no checkpoint in {self.directory}")
    abstract = jax.tree.map(ocp.utils.to_shape_dtype_struct, like)
    try:
      return self.manager.restore(step, args=ocp.args.StandardRestore(abstract))
    except Exception as e:  # orbax raises many types for damaged files
      raise ValueError(f"checkpoint {self.directory / str(step)} is unreadable or does not match the "
                       f"model ({type(e).__name__}: {str(e)[:300]}). Delete that step directory to fall "
                       f"back to an earlier one, or start a new workdir.") from e

  def close(self) -> None:
    self.manager.close()


SELECTION = "selection.json"


class BestParams:
  """The parameters of a run's best validation pass (``TrainConfig.keep_best``), one orbax step
  directory each, and ``selection.json`` ({"metric", "value", "step"}) naming the one in force.

  selection.json is written after its parameters and names a step that is kept (the two newest
  are), so a run killed between the two writes still finds the previous selection whole.
  """

  def __init__(self, directory: str | Path):
    self.directory = Path(directory).absolute()
    self._manager = None

  def _mgr(self):
    if self._manager is None:
      self._manager = ocp.CheckpointManager(
          self.directory, options=ocp.CheckpointManagerOptions(
              max_to_keep=2, create=True, enable_async_checkpointing=False))
    return self._manager

  def selection(self) -> dict | None:
    """{"metric", "value", "step"} of the kept parameters, or None if there are none."""
    path = self.directory / SELECTION
    if not path.exists():
      return None
    sel = read_json(path)
    return sel if (self.directory / str(sel["step"])).is_dir() else None

  def save(self, step: int, params, metric: str, value: float) -> None:
    self._mgr().save(int(step), args=ocp.args.StandardSave(params), force=True)
    self._mgr().wait_until_finished()
    atomic_write_json(self.directory / SELECTION, {"metric": metric, "value": float(value),
                                                   "step": int(step)})

  def restore(self, like):
    """The kept parameters, with the structure (and shardings, if any) of ``like``."""
    sel = self.selection()
    if sel is None:
      raise FileNotFoundError(f"no best-validation parameters in {self.directory}")
    abstract = jax.tree.map(ocp.utils.to_shape_dtype_struct, like)
    try:
      return self._mgr().restore(sel["step"], args=ocp.args.StandardRestore(abstract))
    except Exception as e:  # orbax raises many types for damaged files
      raise ValueError(f"the best-validation parameters {self.directory / str(sel['step'])} are "
                       f"unreadable or do not match the model ({type(e).__name__}: {str(e)[:300]}). "
                       f"Delete {self.directory} to use the run's final state instead.") from e

  def close(self) -> None:
    if self._manager is not None:
      self._manager.close()
      self._manager = None


def config_file(directory: str | Path) -> Path:
  """Where the configs of the checkpoints in ``directory`` are stored (written with the first save)."""
  return Path(directory) / CONFIG


def has_config(directory: str | Path) -> bool:
  """Whether ``directory`` holds a saved run (its config is written before its first step)."""
  return config_file(directory).exists()


def load_config(directory: str | Path) -> dict:
  """The configs stored beside the checkpoints in ``directory``."""
  return read_json(config_file(directory))
