"""Atomic file writes: a killed writer leaves the old file or none, never half a file."""

from __future__ import annotations

import contextlib
import json
import os
import tempfile
import zipfile
import zlib
from pathlib import Path

import numpy as np

TEMP_PREFIX, TEMP_SUFFIX = ".", ".tmp"  # a writer's temporary file beside PATH: .NAME.XXXX.tmp
TEMP_GLOB = f"{TEMP_PREFIX}*{TEMP_SUFFIX}"  # what a killed writer may leave behind
# What np.load and reading an array raise on a truncated or bit-flipped .npz (a bad CRC is a BadZipFile).
NPZ_ERRORS = (zipfile.BadZipFile, zlib.error, EOFError, OSError, ValueError, KeyError)


@contextlib.contextmanager
def atomic_open(path: str | os.PathLike, mode: str = "wb"):
  """Open a temporary file beside ``path``; on clean exit it replaces ``path`` in one rename."""
  path = Path(path)
  path.parent.mkdir(parents=True, exist_ok=True)
  fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f"{TEMP_PREFIX}{path.name}.", suffix=TEMP_SUFFIX)
  try:
    with os.fdopen(fd, mode) as fh:
      yield fh
      fh.flush()
      os.fsync(fh.fileno())
    os.replace(tmp, path)
  except BaseException:
    with contextlib.suppress(FileNotFoundError):
      os.unlink(tmp)
    raise


def atomic_write_npz(path: str | os.PathLike, compress: bool = False, **arrays) -> Path:
  """Write arrays to ``path`` (.npz) atomically; identical arrays give identical bytes."""
  with atomic_open(path, "wb") as fh:
    (np.savez_compressed if compress else np.savez)(fh, **arrays)
  return Path(path)


def atomic_write_json(path: str | os.PathLike, obj) -> Path:
  """Write ``obj`` as indented, key-sorted JSON atomically."""
  with atomic_open(path, "w") as fh:
    json.dump(obj, fh, indent=2, sort_keys=True)
    fh.write("\n")
  return Path(path)


def read_json(path: str | os.PathLike):
  path = Path(path)
  if not path.exists():
    raise FileNotFoundError(f"{path} does not exist")
  try:
    return json.loads(path.read_text())
  except json.JSONDecodeError as e:
    raise ValueError(f"{path} is not valid JSON ({e}); delete it and re-run the stage that writes it") from e


def read_npz(path: str | os.PathLike, keys, fix: str) -> dict[str, np.ndarray]:
  """The arrays ``keys`` (None: all it holds) of the .npz at ``path``, each read whole (which checks
  its CRC); a ValueError naming the file and ``fix`` (what to do) where it is unreadable."""
  path = Path(path)
  if not path.exists():
    raise FileNotFoundError(f"{path} does not exist; {fix}")
  try:
    with np.load(path, allow_pickle=False) as z:
      return {k: z[k] for k in (z.files if keys is None else keys)}
  except NPZ_ERRORS as e:
    raise ValueError(f"{path} is unreadable ({type(e).__name__}: {e}); {fix}") from e
