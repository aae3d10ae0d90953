"""Write and read grasp-label shards (schema in ``dggn_jax.data.schema``)."""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Iterator

import numpy as np

from dggn_jax.data.schema import GRASP_FIELDS, SHARD_GLOB, validate
from dggn_jax.io import NPZ_ERRORS, atomic_write_npz


def write_shard(path: str | os.PathLike, arrays: dict, meta: dict) -> Path:
  """Validate and write one shard atomically (a killed writer leaves no partial file)."""
  validate(arrays, meta)
  blob = np.frombuffer(json.dumps(meta, sort_keys=True).encode(), np.uint8)
  out = {k: np.asarray(arrays[k]) for k in (*GRASP_FIELDS, "seeds")}
  return atomic_write_npz(path, metadata=blob, **out)


def _load(path: str | os.PathLike, arrays: bool) -> tuple[dict[str, np.ndarray] | None, dict]:
  path = Path(path)
  if not path.exists():
    raise FileNotFoundError(f"no shard at {path}")
  try:
    with np.load(path, allow_pickle=False) as z:
      meta = json.loads(bytes(z["metadata"]).decode())
      return ({k: z[k] for k in z.files if k != "metadata"} if arrays else None), meta
  except NPZ_ERRORS as e:  # label_scenes relabels a shard that raises this
    raise ValueError(f"{path} is not a readable grasp shard ({type(e).__name__}: {e}); rerun the stage "
                     "that labelled it (`dggn reproduce ... --stages label` or `eval_label`), which "
                     "labels an unreadable shard again") from e


def read_shard(path: str | os.PathLike) -> tuple[dict[str, np.ndarray], dict]:
  """Arrays and metadata of one shard; ValueError if it is not a readable, valid shard."""
  arrays, meta = _load(path, arrays=True)
  validate(arrays, meta)
  return arrays, meta


def read_meta(path: str | os.PathLike) -> dict:
  """The metadata of one shard alone (its arrays are not read or validated)."""
  return _load(path, arrays=False)[1]


def shard_files(directory: str | os.PathLike) -> list[Path]:
  """Every ``shard_*.npz`` in ``directory``, in sorted order."""
  return sorted(Path(directory).glob(SHARD_GLOB))


def iter_shards(directory: str | os.PathLike) -> Iterator[tuple[Path, dict, dict]]:
  """(path, arrays, meta) of every ``shard_*.npz`` in ``directory``, in sorted order."""
  for path in shard_files(directory):
    arrays, meta = read_shard(path)
    yield path, arrays, meta


def load_grasps(directory: str | os.PathLike) -> dict[str, np.ndarray]:
  """All per-grasp arrays of a directory's shards, concatenated."""
  parts = [arrays for _, arrays, _ in iter_shards(directory)]
  if not parts:
    raise FileNotFoundError(f"no shard_*.npz in {directory}")
  return {k: np.concatenate([p[k] for p in parts]) for k in GRASP_FIELDS}


def labelled_gripper(directory: str | os.PathLike) -> dict:
  """The hand (``GripperSpec.to_dict()``) that labelled every shard of ``directory``: what an
  outcome network trained on them must draw into its pre-grasp images. Raises if the directory has
  no shards or its shards were labelled with different hands."""
  from dggn_jax.sim.gripper import GripperSpec
  hands: dict[str, list[str]] = {}
  for path in shard_files(directory):
    meta = read_meta(path)
    if "gripper" not in meta:
      raise ValueError(f"{path} is not a readable grasp shard: its metadata has no gripper")
    hand = GripperSpec.from_dict(meta["gripper"]).to_dict()  # one form per hand (60 and 60.0 alike)
    hands.setdefault(json.dumps(hand, sort_keys=True), []).append(path.name)
  if not hands:
    raise FileNotFoundError(f"no shard_*.npz in {directory}; run `dggn label` first")
  if len(hands) > 1:
    listed = "; ".join(f"{json.loads(h)} ({len(n)} shards, e.g. {n[0]})" for h, n in hands.items())
    raise ValueError(f"the shards of {directory} were labelled with different grippers: {listed}. "
                     "Relabel them with one hand (delete the others' shards)")
  return json.loads(next(iter(hands)))
