"""The trial model: the static scene (table + object, collision pieces only) plus the gripper.

``build_trial_model`` returns a ``TrialModel``: the compiled ``mujoco.MjModel`` whose ``qpos0`` holds
the *static scene* (the object brought to rest on the table by C MuJoCo, the gripper parked out of
the way) together with the indices every trial needs. MJX and the C reference read the same one.
"""

from __future__ import annotations

import dataclasses

import mujoco
import numpy as np

from dggn_jax.objects.asset import ObjectAsset
from dggn_jax.scene import COLLISION_GROUP, ObjectPose, scene_spec
from dggn_jax.sim.gripper import (FINGER_BODIES, FINGER_GEOMS, GRIPPER_BIT, GRIPPER_BODY, OBJECT_BIT,
                                  PALM_GEOM, TABLE_BIT, GripperSpec, add_gripper)
from dggn_jax.sim.settings import PLANE_PAIRS, TrialSettings

PARK_POS = (0.0, 0.0, 2.0)  # where the gripper waits while the scene settles (far above it)
PARK_ACTION = PARK_POS + (0.0, 0.0, 0.0)  # the parked pose as an action (x, y, z, roll, pitch, yaw)


@dataclasses.dataclass(frozen=True)
class TrialModel:
  """A compiled trial model and the indices into it (all plain ints / int tuples).

  mj_model.qpos0 is the static scene: object at rest, gripper parked at ``PARK_POS``, fingers open.
  ``check_model`` is the model whose contacts decide ``in_collision`` at placement: it has every
  gripper pair and no contact caps (``max_geom_pairs`` & co. would cut the very pairs a placement
  check must see). It is ``mj_model`` itself unless ``settings.palm_contacts`` is False (then the
  dynamics model has no palm contacts, see TrialSettings) or a cap is set.
  """
  mj_model: mujoco.MjModel
  check_model: mujoco.MjModel
  settings: TrialSettings
  gripper: GripperSpec
  object_body: int
  object_qposadr: int  # free joint: pos (3) then quat (4)
  gripper_qposadr: int  # free joint of the hand
  finger_qposadr: tuple[int, int]
  finger_geoms: tuple[int, int]
  object_geoms: tuple[int, ...]
  gripper_geoms: tuple[int, ...]
  table_geom: int
  settled_pose: ObjectPose  # the object's pose in the static scene


def _collision_bits(spec: mujoco.MjSpec) -> None:
  """Table and object geoms of the scene get their contact bits (see dggn_jax.sim.gripper)."""
  for geom in spec.geoms:
    if geom.name == "table":
      geom.contype, geom.conaffinity = TABLE_BIT, OBJECT_BIT | GRIPPER_BIT
    elif geom.name.startswith("object_piece"):
      geom.contype, geom.conaffinity = OBJECT_BIT, TABLE_BIT | GRIPPER_BIT


FILLER_SIZE = 5e-4  # m: half-size of a filler piece's tetrahedron


def filler_count(num_pieces: int, bins: tuple) -> int:
  """How many filler pieces bring ``num_pieces`` to its bin (0 without bins or above the last)."""
  return next((b - num_pieces for b in bins if b >= num_pieces), 0)


def add_filler_pieces(spec: mujoco.MjSpec, asset: ObjectAsset, count: int) -> None:
  """``count`` inert collision pieces on the object body, named like its pieces (same contact bits).

  Each is a 1 mm tetrahedron with no mass at the centroid of the object's largest piece, i.e. deep
  inside solid material: a finger or the table reaches it only through that piece, which stops
  them first. They exist so that objects of different piece counts have trial models of one
  structure (one MJX program); MJX still computes their pairs, which costs time per step.
  """
  if count <= 0:
    return
  from dggn_jax.scene import piece_volumes
  body = next(b for b in spec.bodies if b.name == "object")
  big = np.asarray(asset.pieces[int(np.argmax(piece_volumes(asset)))], np.float64)
  centre = big.mean(axis=0)
  tet = FILLER_SIZE * np.array([[1, 1, 1], [1, -1, -1], [-1, 1, -1], [-1, -1, 1]], np.float64)
  first = len(asset.pieces)
  for i in range(first, first + count):
    name = f"object_piece{i}"
    spec.add_mesh(name=name, uservert=(centre + tet).ravel().tolist())
    body.add_geom(name=name, type=mujoco.mjtGeom.mjGEOM_MESH, meshname=name, density=0.0,
                  friction=[asset.friction, 0.005, 0.0001], group=COLLISION_GROUP,
                  rgba=list(asset.rgba))


def trial_spec(asset: ObjectAsset, pose: ObjectPose, gripper: GripperSpec,
               settings: TrialSettings, *, palm_contacts: bool = True) -> mujoco.MjSpec:
  """MjSpec of the trial scene: ``scene_spec(visual=False)`` + gripper + contact caps.

  ``palm_contacts=False`` gives the palm no contacts at all (contype = conaffinity = 0).
  """
  spec = scene_spec(asset, pose, collision=True, visual=False, timestep=settings.timestep)
  add_filler_pieces(spec, asset, filler_count(len(asset.pieces), settings.piece_bins))
  _collision_bits(spec)
  add_gripper(spec, gripper, pos=PARK_POS)
  if not palm_contacts:
    for geom in spec.geoms:
      if geom.name == PALM_GEOM:
        geom.contype = geom.conaffinity = 0
  for field, name in (("max_contact_points",) * 2, ("max_geom_pairs",) * 2, ("max_plane_pairs", PLANE_PAIRS)):
    value = int(getattr(settings, field))
    if value > 0:
      spec.add_numeric(name=name, data=[float(value)])
  return spec


def _index(model: mujoco.MjModel, check_model: mujoco.MjModel, gripper: GripperSpec, settings: TrialSettings,
           settled: ObjectPose) -> TrialModel:
  obj_body = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "object")
  hand_body = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, GRIPPER_BODY)
  jnt = lambda name: mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, name)
  geom = lambda name: mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, name)
  gripper_bodies = {hand_body} | {mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, b)
                                  for b in FINGER_BODIES}
  return TrialModel(
      mj_model=model, check_model=check_model, settings=settings, gripper=gripper, object_body=int(obj_body),
      object_qposadr=int(model.jnt_qposadr[jnt("object_free")]),
      gripper_qposadr=int(model.jnt_qposadr[jnt(f"{GRIPPER_BODY}_free")]),
      finger_qposadr=tuple(int(model.jnt_qposadr[jnt(b)]) for b in FINGER_BODIES),
      finger_geoms=tuple(int(geom(g)) for g in FINGER_GEOMS),
      object_geoms=tuple(int(g) for g in range(model.ngeom) if model.geom_bodyid[g] == obj_body),
      gripper_geoms=tuple(int(g) for g in range(model.ngeom) if model.geom_bodyid[g] in gripper_bodies),
      table_geom=int(geom("table")), settled_pose=settled)


def compile_trial_models(asset: ObjectAsset, pose: ObjectPose, gripper: GripperSpec,
                         settings: TrialSettings) -> tuple[mujoco.MjModel, mujoco.MjModel]:
  """(dynamics model, check model) of the trial scene, ``settings``' physics options written in.
  The check model is the dynamics model itself unless the latter lacks palm contacts or has a
  contact cap: the placement check sees every pair, uncut (see TrialModel)."""
  model = trial_spec(asset, pose, gripper, settings,
                     palm_contacts=settings.palm_contacts).compile()
  settings.apply(model)
  check = model
  uncapped = settings.replace(max_contact_points=-1, max_geom_pairs=-1, max_plane_pairs=-1)
  if not settings.palm_contacts or uncapped != settings:
    check = trial_spec(asset, pose, gripper, uncapped, palm_contacts=True).compile()
    settings.apply(check)
  return model, check


def build_trial_model(asset: ObjectAsset, pose: ObjectPose, gripper: GripperSpec = GripperSpec(),
                      settings: TrialSettings = TrialSettings()) -> TrialModel:
  """Compile the trial model and settle the static scene (``settings.settle_steps`` of C MuJoCo).

  Settling starts from ``pose`` with zero velocity, gripper parked; the resting object pose becomes
  ``qpos0`` (so ``mj_resetData`` / ``mjx.make_data`` start every trial from the static scene).
  Raises ValueError if the object does not come to rest (it fell off, or keeps moving).
  """
  model, check = compile_trial_models(asset, pose, gripper, settings)
  tm = _index(model, check, gripper, settings, pose)
  data = mujoco.MjData(model)
  for _ in range(int(settings.settle_steps)):
    mujoco.mj_step(model, data)
  a = tm.object_qposadr
  q = data.qpos[a:a + 7].copy()
  speed = float(np.abs(data.qvel).max()) if model.nv else 0.0
  if not np.all(np.isfinite(q)) or q[2] < -0.01 or speed > 0.05:
    raise ValueError(f"object {asset.name!r} did not come to rest at {pose} within "
                     f"{settings.settle_steps} steps (qpos {q}, max |qvel| {speed:.3g})")
  q[3:] /= np.linalg.norm(q[3:])
  model.qpos0[a:a + 7] = q
  check.qpos0[a:a + 7] = q
  settled = ObjectPose(pos=tuple(float(x) for x in q[:3]), quat=tuple(float(x) for x in q[3:]))
  return dataclasses.replace(tm, settled_pose=settled)


def lift_profile(lift_steps: int, lift_height: float) -> np.ndarray:
  """Target height offsets (lift_steps,) of the lift phase: smooth-step from ~0 to lift_height.
  NumPy only, so that the C MuJoCo trial (and its worker processes) need not import JAX."""
  u = np.arange(1, lift_steps + 1, dtype=np.float64) / lift_steps
  return (lift_height * u * u * (3.0 - 2.0 * u)).astype(np.float32)
