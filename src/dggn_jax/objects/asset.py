"""An object as every stage sees it: a watertight visual mesh plus convex collision pieces.

Frame: metres, z-up, resting base at z = 0, centred on the z axis. The file format is one ``.npz``
per object (arrays only, written atomically, byte-identical for identical content) plus the same
metadata in JSON inside it, so a set can be diffed, hashed and reloaded without trimesh.
"""

from __future__ import annotations

import dataclasses
import json
import os
import re
from pathlib import Path

import numpy as np

from dggn_jax.io import atomic_write_npz

# The generated categories. A user's imported meshes may name others ("drill", "toy_car"): a category
# is a label that evaluation and planning tables group by, so any short lower-case name will do.
CATEGORIES = ("bottle", "bowl", "cup", "plate", "mug", "sugarbowl", "teapot")
_CATEGORY_RE = re.compile(r"[a-z][a-z0-9_]{0,31}")
# Keys of a results-table row beside its categories (the overall figure; planning's counts and time).
NOT_CATEGORIES = ("all", "searches", "successes", "mean_steps_to_success", "seconds", "spread")


def check_category(name: str) -> str:
  """``name`` if it is a usable category: one of CATEGORIES or 1-32 lower-case letters, digits, '_'."""
  if not isinstance(name, str) or not _CATEGORY_RE.fullmatch(name) or name in NOT_CATEGORIES:
    raise ValueError(f"category {name!r} must be 1-32 lower-case letters, digits or '_', starting with a "
                     f"letter, and not one of {', '.join(NOT_CATEGORIES)} (a generated category: "
                     f"{', '.join(CATEGORIES)}; or your own, e.g. 'drill')")
  return name


def category_order(names) -> list[str]:
  """The distinct categories among ``names`` (a table row's keys, say) in table order: the generated
  ones first, as CATEGORIES lists them, then a user's own, alphabetically."""
  names = set(names) - set(NOT_CATEGORIES)
  return [c for c in CATEGORIES if c in names] + sorted(names - set(CATEGORIES))


@dataclasses.dataclass(frozen=True)
class ObjectAsset:
  """One object. ``pieces`` are vertex arrays (n_i, 3) whose convex hulls make the collision shape."""
  name: str
  category: str
  visual_vertices: np.ndarray  # (V, 3) float64
  visual_faces: np.ndarray  # (F, 3) int32, outward-facing, watertight
  pieces: tuple[np.ndarray, ...]  # convex pieces, each (n_i, 3) float64
  mass: float  # kg
  friction: float = 0.8  # sliding friction coefficient (MuJoCo geom friction[0])
  rgba: tuple[float, float, float, float] = (0.8, 0.5, 0.3, 1.0)
  params: dict = dataclasses.field(default_factory=dict)  # generator parameters, for the record

  def __post_init__(self):
    v, f = np.asarray(self.visual_vertices), np.asarray(self.visual_faces)
    if v.ndim != 2 or v.shape[1] != 3 or len(v) < 4:
      raise ValueError(f"{self.name}: visual_vertices must be (V>=4, 3), got {v.shape}")
    if f.ndim != 2 or f.shape[1] != 3 or len(f) < 4:
      raise ValueError(f"{self.name}: visual_faces must be (F>=4, 3), got {f.shape}")
    if not np.all(np.isfinite(v)):
      raise ValueError(f"{self.name}: visual_vertices hold non-finite values")
    if f.min() < 0 or f.max() >= len(v):
      raise ValueError(f"{self.name}: visual_faces index outside the {len(v)} vertices")
    if not self.pieces:
      raise ValueError(f"{self.name}: needs at least one convex collision piece")
    for i, p in enumerate(self.pieces):
      p = np.asarray(p)
      if p.ndim != 2 or p.shape[1] != 3 or len(p) < 4 or not np.all(np.isfinite(p)):
        raise ValueError(f"{self.name}: piece {i} must be finite (n>=4, 3), got {p.shape}")
    if not (np.isfinite(self.mass) and self.mass > 0):
      raise ValueError(f"{self.name}: mass must be positive, got {self.mass}")

  @property
  def bounds(self) -> np.ndarray:
    """(2, 3) axis-aligned bounds of the visual mesh."""
    v = np.asarray(self.visual_vertices)
    return np.stack([v.min(0), v.max(0)])

  def metadata(self) -> dict:
    return {"name": self.name, "category": self.category, "mass": float(self.mass),
            "friction": float(self.friction), "rgba": [float(c) for c in self.rgba],
            "params": self.params, "num_pieces": len(self.pieces)}

  def save(self, path: str | os.PathLike) -> Path:
    """Write ``path`` (.npz) atomically: a killed writer leaves no half file behind."""
    sizes = np.array([len(p) for p in self.pieces], np.int32)
    arrays = {
        "visual_vertices": np.asarray(self.visual_vertices, np.float64),
        "visual_faces": np.asarray(self.visual_faces, np.int32),
        "piece_vertices": np.concatenate([np.asarray(p, np.float64) for p in self.pieces]),
        "piece_sizes": sizes,
        "metadata": np.frombuffer(json.dumps(self.metadata(), sort_keys=True).encode(), np.uint8),
    }
    return atomic_write_npz(path, **arrays)

  @classmethod
  def load(cls, path: str | os.PathLike) -> "ObjectAsset":
    path = Path(path)
    if not path.exists():
      raise FileNotFoundError(f"no object file at {path}")
    try:
      with np.load(path) as z:
        meta = json.loads(bytes(z["metadata"]).decode())
        pv, sizes = z["piece_vertices"], z["piece_sizes"]
        pieces = tuple(np.split(pv, np.cumsum(sizes)[:-1]))
        return cls(name=meta["name"], category=meta["category"], visual_vertices=z["visual_vertices"],
                   visual_faces=z["visual_faces"], pieces=pieces, mass=meta["mass"],
                   friction=meta["friction"], rgba=tuple(meta["rgba"]), params=meta.get("params", {}))
    except (KeyError, ValueError, OSError) as e:
      raise ValueError(f"{path} is not a readable dggn object file: {e}") from e
