"""Static scenes (paper Sec. IV-A): one object resting in a stable pose on the table, no gripper.

A scene is sampled by giving the object a random yaw about world z and a random table position
within ``xy_range`` of the origin, dropping it from ``drop_height`` above the table with a small
random tilt (so that only stable rest poses survive) in C MuJoCo
(collision pieces only, ``scene_spec(..., visual=False)``) and stepping until it is at rest. A drop
that tips the object over (tilt above ``max_tilt_deg``), never comes to rest within ``max_steps``,
or leaves the voxel grid is rejected and re-sampled with fresh random numbers.

Everything is deterministic from ``seed``: each object draws from its own generator seeded by
``(seed, crc32(object name))``, so adding an object to a set does not change the others' scenes.
"""

from __future__ import annotations

import dataclasses
import math
import os
import zlib
from pathlib import Path

import mujoco
import numpy as np

from dggn_jax.geometry import VoxelGrid
from dggn_jax.io import atomic_write_json, read_json
from dggn_jax.objects.asset import ObjectAsset
from dggn_jax.rig import DEFAULT_GRID
from dggn_jax.scene import ObjectPose, scene_spec

SCENES_FORMAT = "dggn_jax.scenes/1"


@dataclasses.dataclass(frozen=True)
class SettleConfig:
  """How a scene's object is dropped and when it counts as resting."""
  xy_range: float = 0.03  # position uniform in [-xy_range, xy_range]^2 (m)
  drop_height: float = 0.005  # base starts this far above the table (m)
  drop_tilt_deg: float = 2.0  # and tilted up to this much about a random horizontal axis, so a
  # pose balanced on an edge or tip (an unstable equilibrium) falls instead of staying put
  max_steps: int = 1500  # give up after this many physics steps (3 s at 2 ms)
  rest_steps: int = 50  # at rest = below both speeds for this many consecutive steps
  rest_lin_speed: float = 1e-3  # m/s
  rest_ang_speed: float = 1e-2  # rad/s
  max_tilt_deg: float = 10.0  # object z axis vs world z; more = fell over
  max_tries: int = 20  # re-samples per scene before giving up
  grid_tol: float = 0.002  # resting contacts sink this far below the table without leaving the grid


@dataclasses.dataclass(frozen=True)
class Scene:
  """One static scene: which object, and the pose it came to rest in."""
  scene_id: str
  object_name: str
  category: str
  split: str
  pose: ObjectPose
  settle_steps: int = 0  # physics steps until at rest (2 ms each by default)

  def to_dict(self) -> dict:
    return {"scene_id": self.scene_id, "object_name": self.object_name, "category": self.category,
            "split": self.split, "pos": [float(v) for v in self.pose.pos],
            "quat": [float(v) for v in self.pose.quat], "settle_steps": int(self.settle_steps)}

  @classmethod
  def from_dict(cls, d: dict) -> "Scene":
    try:
      pos, quat = tuple(float(v) for v in d["pos"]), tuple(float(v) for v in d["quat"])
      if len(pos) != 3 or len(quat) != 4:
        raise ValueError(f"pos must have 3 and quat 4 entries, got {pos}, {quat}")
      return cls(scene_id=str(d["scene_id"]), object_name=str(d["object_name"]),
                 category=str(d["category"]), split=str(d["split"]), pose=ObjectPose(pos, quat),
                 settle_steps=int(d.get("settle_steps", 0)))
    except KeyError as e:
      raise ValueError(f"scene record lacks field {e}: {d!r}") from e


def _tilt_deg(quat: np.ndarray) -> float:
  """Angle (degrees) between the object's z axis and world z for a unit quaternion (w, x, y, z)."""
  w, x, y, z = quat
  zz = 1.0 - 2.0 * (x * x + y * y)  # R[2, 2]
  return math.degrees(math.acos(max(-1.0, min(1.0, zz))))


def _tilted_yaw_quat(yaw: float, tilt_axis: float, tilt: float) -> tuple[float, float, float, float]:
  """Quaternion (w, x, y, z) of a yaw about world z followed by a tilt about the horizontal axis
  at angle ``tilt_axis`` from world x."""
  qy = np.array([math.cos(0.5 * yaw), 0.0, 0.0, math.sin(0.5 * yaw)])
  s = math.sin(0.5 * tilt)
  qt = np.array([math.cos(0.5 * tilt), s * math.cos(tilt_axis), s * math.sin(tilt_axis), 0.0])
  w1, x1, y1, z1 = qt
  w2, x2, y2, z2 = qy
  q = np.array([w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2, w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
                w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2, w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2])
  return tuple(float(v) for v in q / np.linalg.norm(q))


def posed_vertices(asset: ObjectAsset, pose: ObjectPose) -> np.ndarray:
  """World coordinates (V, 3) of the asset's visual mesh vertices at ``pose``."""
  w, x, y, z = np.asarray(pose.quat, np.float64) / np.linalg.norm(pose.quat)
  R = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])
  return np.asarray(asset.visual_vertices, np.float64) @ R.T + np.asarray(pose.pos, np.float64)


def inside_grid(asset: ObjectAsset, pose: ObjectPose, grid: VoxelGrid, tol: float = 0.0) -> bool:
  """Whether the posed visual mesh lies within the grid's bounds grown by ``tol`` metres."""
  v = posed_vertices(asset, pose)
  return bool(np.all(v.min(0) >= np.asarray(grid.lower) - tol)
              and np.all(v.max(0) <= np.asarray(grid.upper) + tol))


def settle(asset: ObjectAsset, pose: ObjectPose, config: SettleConfig = SettleConfig()
           ) -> tuple[ObjectPose, int, bool]:
  """Drop the object from ``pose`` onto the table in C MuJoCo and step until it rests.

  Returns (final pose, steps taken, at_rest). ``at_rest`` is False if it never settled within
  ``config.max_steps``; the caller decides about tilt.
  """
  model = scene_spec(asset, pose, visual=False).compile()
  data = mujoco.MjData(model)
  mujoco.mj_forward(model, data)
  calm = 0
  for step in range(1, config.max_steps + 1):
    mujoco.mj_step(model, data)
    lin = float(np.linalg.norm(data.qvel[:3]))
    ang = float(np.linalg.norm(data.qvel[3:6]))
    calm = calm + 1 if (lin < config.rest_lin_speed and ang < config.rest_ang_speed) else 0
    if calm >= config.rest_steps:
      break
  quat = np.asarray(data.qpos[3:7], np.float64)
  quat = quat / np.linalg.norm(quat)
  if quat[0] < 0:
    quat = -quat
  final = ObjectPose(tuple(float(v) for v in data.qpos[:3]), tuple(float(v) for v in quat))
  return final, step, calm >= config.rest_steps


class NoStableScene(ValueError):
  """``sample_scene`` found no resting pose; ``reasons`` says why the drops failed."""

  def __init__(self, message: str, reasons: list[str]):
    super().__init__(message)
    self.reasons = reasons


# Reasons of a failed drop that are about the object's size, not its balance.
GRID_REASONS = ("start pose outside the grid", "came to rest outside the grid")


def sample_scene(asset: ObjectAsset, rng: np.random.Generator, *, grid: VoxelGrid = DEFAULT_GRID,
                 config: SettleConfig = SettleConfig()) -> tuple[ObjectPose, int]:
  """A resting pose (and its settle steps) of ``asset``: random yaw and xy, dropped, at rest, upright.

  Raises NoStableScene (a ValueError) if ``config.max_tries`` drops all fell over, never settled or
  left the grid.
  """
  reasons = []
  for _ in range(config.max_tries):
    yaw = rng.uniform(-math.pi, math.pi)
    xy = rng.uniform(-config.xy_range, config.xy_range, size=2)
    tilt_axis = rng.uniform(-math.pi, math.pi)
    tilt = math.radians(rng.uniform(0.0, config.drop_tilt_deg))
    start = ObjectPose((float(xy[0]), float(xy[1]), float(config.drop_height)),
                       _tilted_yaw_quat(yaw, tilt_axis, tilt))
    if not inside_grid(asset, start, grid):
      reasons.append("start pose outside the grid")
      continue
    pose, steps, rest = settle(asset, start, config)
    tilt = _tilt_deg(np.asarray(pose.quat))
    if not rest:
      reasons.append(f"not at rest after {steps} steps")
    elif tilt > config.max_tilt_deg:
      reasons.append(f"fell over (tilt {tilt:.1f} deg)")
    elif not inside_grid(asset, pose, grid, tol=config.grid_tol):
      reasons.append("came to rest outside the grid")
    else:
      return pose, steps
  raise NoStableScene(f"object {asset.name!r}: no stable scene in {config.max_tries} drops: "
                      f"{sorted(set(reasons))}", sorted(set(reasons)))


def scene_rng(seed: int, object_name: str) -> np.random.Generator:
  """The generator of one object's scenes: independent of the other objects in the set."""
  return np.random.default_rng([int(seed), zlib.crc32(object_name.encode())])


def sample_scenes(object_set, scenes_per_object: int, seed: int, *, grid: VoxelGrid = DEFAULT_GRID,
                  config: SettleConfig = SettleConfig()) -> list[Scene]:
  """``scenes_per_object`` static scenes of every object in ``object_set``, deterministic in ``seed``.

  object_set: has ``.entries`` (each with name, category, split) and ``.asset(name) -> ObjectAsset``
  (``dggn_jax.objects.sets.ObjectSet``). Scene ids are ``<object name>-<k:03d>``.
  """
  if int(scenes_per_object) < 1:
    raise ValueError(f"scenes_per_object must be >= 1, got {scenes_per_object}")
  scenes = []
  for entry in object_set.entries:
    asset = object_set.asset(entry.name)
    rng = scene_rng(seed, entry.name)
    for k in range(int(scenes_per_object)):
      pose, steps = sample_scene(asset, rng, grid=grid, config=config)
      scenes.append(Scene(scene_id=f"{entry.name}-{k:03d}", object_name=entry.name,
                          category=entry.category, split=entry.split, pose=pose, settle_steps=steps))
  return scenes


def save_scenes(path: str | os.PathLike, scenes: list[Scene], **meta) -> Path:
  """Write scenes (and any JSON-able ``meta``, e.g. seed) to ``path`` atomically as JSON."""
  ids = [s.scene_id for s in scenes]
  if len(set(ids)) != len(ids):
    raise ValueError("scene ids must be unique")
  return atomic_write_json(path, {"format": SCENES_FORMAT, "meta": meta,
                                  "scenes": [s.to_dict() for s in scenes]})


def load_scenes(path: str | os.PathLike) -> list[Scene]:
  """Scenes written by ``save_scenes``."""
  if not Path(path).exists():
    raise FileNotFoundError(f"no scenes at {path}: render them first (`dggn render --objects OBJECTS "
                            f"--out {Path(path).parent}`, or the pipeline's render stage: `dggn reproduce "
                            "--recipe R --workdir W --stages objects render`)")
  doc = read_json(path)
  if not isinstance(doc, dict) or doc.get("format") != SCENES_FORMAT:
    raise ValueError(f"{path} is not a {SCENES_FORMAT} file")
  return [Scene.from_dict(d) for d in doc["scenes"]]


def load_scenes_meta(path: str | os.PathLike) -> dict:
  """The ``meta`` written with the scenes (seed, scenes per object, ...)."""
  doc = read_json(path)
  if not isinstance(doc, dict) or doc.get("format") != SCENES_FORMAT:
    raise ValueError(f"{path} is not a {SCENES_FORMAT} file")
  return dict(doc.get("meta", {}))
