"""The static scene as a MuJoCo model: a table (the plane z = 0) and one object resting on it.

Render and simulation build on the same spec, so the object they see is the same object. The grasp
simulator adds its gripper to this spec (``dggn_jax.sim``).

Geom groups: 0 = table, 1 = object collision pieces (convex; what physics sees), 2 = object
visual mesh (concave, watertight; what cameras see, ``contype = conaffinity = 0``).
"""

from __future__ import annotations

import dataclasses

import mujoco
import numpy as np
from scipy.spatial import ConvexHull

from dggn_jax.objects.asset import ObjectAsset

TABLE_GROUP, COLLISION_GROUP, VISUAL_GROUP = 0, 1, 2
TABLE_RGBA = (0.55, 0.55, 0.6, 1.0)
LIGHT_DIR = (-0.3, 0.3, -1.0)  # direction the scene's one light ("sun") shines along, world frame


@dataclasses.dataclass(frozen=True)
class ObjectPose:
  """Where the object rests: position (3,) of its frame and orientation quaternion (w, x, y, z)."""
  pos: tuple[float, float, float]
  quat: tuple[float, float, float, float]


def piece_volumes(asset: ObjectAsset) -> np.ndarray:
  """Volume (m^3) of each collision piece's convex hull."""
  return np.array([ConvexHull(np.asarray(p)).volume for p in asset.pieces])


def add_object(spec: mujoco.MjSpec, asset: ObjectAsset, pose: ObjectPose, *, name: str = "object",
               collision: bool = True, visual: bool = True, free: bool = True) -> mujoco.MjsBody:
  """Add ``asset`` as a body (free-floating unless ``free=False``) at ``pose``; returns the body.

  Mass is the asset's: every collision piece gets the density mass / (sum of hull volumes), so
  MuJoCo's inertia is that of the collision shape. The visual mesh has no mass and no contacts.
  """
  body = spec.worldbody.add_body(name=name, pos=list(pose.pos), quat=list(pose.quat))
  if free:
    body.add_freejoint(name=f"{name}_free")
  if collision:
    density = asset.mass / float(np.sum(piece_volumes(asset)))
    for i, piece in enumerate(asset.pieces):
      mesh = f"{name}_piece{i}"
      spec.add_mesh(name=mesh, uservert=np.asarray(piece, np.float64).ravel().tolist())
      body.add_geom(name=mesh, type=mujoco.mjtGeom.mjGEOM_MESH, meshname=mesh, density=density,
                    friction=[asset.friction, 0.005, 0.0001], group=COLLISION_GROUP,
                    rgba=list(asset.rgba))
  else:
    body.mass = asset.mass
    body.inertia = [1e-4, 1e-4, 1e-4]
    body.explicitinertial = True
  if visual:
    mesh = f"{name}_visual"
    spec.add_mesh(name=mesh, uservert=np.asarray(asset.visual_vertices, np.float64).ravel().tolist(),
                  userface=np.asarray(asset.visual_faces, np.int32).ravel().tolist())
    body.add_geom(name=mesh, type=mujoco.mjtGeom.mjGEOM_MESH, meshname=mesh, contype=0,
                  conaffinity=0, group=VISUAL_GROUP, density=0.0, rgba=list(asset.rgba))
  return body


def scene_spec(asset: ObjectAsset, pose: ObjectPose, *, collision: bool = True, visual: bool = True,
               timestep: float = 0.002) -> mujoco.MjSpec:
  """Spec of the static scene: the table plane, a light, and the object at ``pose``."""
  spec = mujoco.MjSpec()
  spec.option.timestep = timestep
  spec.worldbody.add_geom(name="table", type=mujoco.mjtGeom.mjGEOM_PLANE, size=[0.6, 0.6, 0.01],
                          friction=[0.8, 0.005, 0.0001], group=TABLE_GROUP, rgba=list(TABLE_RGBA))
  spec.worldbody.add_light(name="sun", pos=[0.3, -0.3, 1.0], dir=list(LIGHT_DIR))
  add_object(spec, asset, pose, collision=collision, visual=visual)
  return spec
