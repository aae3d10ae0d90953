"""One grasp trial in MJX (the paper appendix's protocol), pure and unbatched: vmap at the call site.

Protocol, starting from the static scene (``TrialModel.mj_model.qpos0``):

1. **Place.** The open gripper (fingers at 0) is put at ``T_world_grasp = action_to_transform(a)``
   with zero velocity; its mocap target is put at the same pose. One ``mjx.forward`` of the
   check model (every gripper pair, see ``TrialModel.check_model``) finds the starting contacts.
2. **Close** for ``close_steps``: both finger actuators target fully closed (force-limited).
3. **Lift** for ``lift_steps``: the target rises ``lift_height`` along world +z (smooth-step).
4. **Hold** for ``hold_steps``: the target stays put, so a slipping object has time to fall.

Outcome (the same definition in ``dggn_jax.sim.reference``):

* ``in_collision``: at placement any gripper geom penetrates the object or the table deeper than
  ``collision_depth``. It is **labelled failure**: a real arm could not reach it without pushing
  the scene first. ``trial`` still simulates it (no branch) and it stays ``valid``; with
  ``TrialSettings.early_exit`` the batched labellers do not simulate it (``dggn_jax.sim.multi``).
* ``valid``: the action was finite and at every step all of qpos / qvel were finite and every
  |qvel| < ``max_speed``. An invalid trial is never a success (and is counted by the labeller).
* ``held``: at the end both finger pads touch the object (a pad-object contact with distance < 0).
* ``success = valid & ~in_collision & held & (object rise >= min_object_rise)``: the object is
  still between the fingers after the lift ("check whether the object is still between gripper
  fingers"), in contact with both pads rather than merely near them, so rim and handle grasps count.
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct
from dggn_jax.mjx_import import mjx

from dggn_jax.geometry import _check_shape, euler_to_quat
from dggn_jax.sim.collide import merged_collisions, rounded_hulls
from dggn_jax.sim.model import PARK_ACTION, TrialModel, lift_profile


@struct.dataclass
class TrialResult:
  """Outcome of one trial (each field a scalar; a leading batch axis under vmap)."""
  success: jax.Array  # bool
  valid: jax.Array  # bool
  in_collision: jax.Array  # bool
  held: jax.Array  # bool: both pads touch the object at the end
  object_rise: jax.Array  # float: object frame's z at the end minus in the static scene (m)


@struct.dataclass
class MjxTrial:
  """What ``trial`` needs: the MJX model, a data template and static indices / settings."""
  model: mjx.Model
  data0: mjx.Data
  check_model: mjx.Model
  check_data0: mjx.Data
  gripper_qposadr: int = struct.field(pytree_node=False)
  object_qposadr: int = struct.field(pytree_node=False)
  finger_geoms: tuple = struct.field(pytree_node=False)
  object_geom_mask: tuple = struct.field(pytree_node=False)  # (ngeom,) bools
  gripper_geom_mask: tuple = struct.field(pytree_node=False)
  finger_travel: float = struct.field(pytree_node=False)
  close_steps: int = struct.field(pytree_node=False)
  lift_steps: int = struct.field(pytree_node=False)
  hold_steps: int = struct.field(pytree_node=False)
  lift_height: float = struct.field(pytree_node=False)
  min_object_rise: float = struct.field(pytree_node=False)
  collision_depth: float = struct.field(pytree_node=False)
  max_speed: float = struct.field(pytree_node=False)
  # Collide all convex pieces in one call per collision function (dggn_jax.sim.collide); False:
  # MJX's own driver, one call per piece (the hulls are then left at their own sizes).
  merged: bool = struct.field(pytree_node=False, default=True)
  # TrialSettings.early_exit: the batched labellers run the phases apart and drop decided trials.
  early_exit: bool = struct.field(pytree_node=False, default=False)


# Model fields that stepping never reads once ``put_model`` has built the convex hulls
# (``mesh_convex``): only ray casting and height fields use them. MJX keeps them as NumPy arrays,
# i.e. as part of the jit cache key, so two objects with different triangle meshes (or merely
# different vertex orders) would never share a compiled trial.
_UNREAD_MESH_COUNTS = ("nmeshvert", "nmeshnormal", "nmeshtexcoord", "nmeshface", "nmeshgraph",
                       "nmeshpoly", "nmeshpolyvert", "nmeshpolymap")
# Likewise never read by MJX's step (C MuJoCo's shortcut flags for coinciding frames, the model's
# hash, the offsets of names): zeroed.
_UNREAD_ZEROED = ("body_sameframe", "geom_sameframe", "site_sameframe", "signature")


def _put_model(m) -> mjx.Model:
  """``mjx.put_model`` with the static mesh fields that stepping never reads emptied.

  Every ``mesh_*`` array becomes zero-length and the mesh size counters 0 (``nmesh`` stays);
  ``geom_rbound_hfield``, the frame shortcut flags, the signature and the name offsets are zeroed
  (but the numerics': MJX reads ``max_geom_pairs`` / ``max_contact_points`` by name), so scenes
  whose trial models differ only in their meshes' geometry share one compiled program
  (``dggn_jax.sim.multi`` pads the hulls themselves). The trial never casts rays on this model
  (rendering builds its own).
  """
  model = mjx.put_model(m)
  impl = model._impl.replace(geom_rbound_hfield=np.zeros_like(np.asarray(model._impl.geom_rbound_hfield)))
  empty = {f.name: np.zeros((0,) + np.shape(getattr(model, f.name))[1:], np.asarray(getattr(model, f.name)).dtype)
           for f in dataclasses.fields(model) if f.name.startswith("mesh_")}
  counts = {name: 0 for name in _UNREAD_MESH_COUNTS if hasattr(model, name)}
  zeroed = {f.name: np.zeros_like(np.asarray(getattr(model, f.name)))
            for f in dataclasses.fields(model)
            if f.name in _UNREAD_ZEROED or (f.name.startswith("name_") and f.name.endswith("adr")
                                            and f.name != "name_numericadr")}
  return model.replace(_impl=impl, **empty, **counts, **zeroed)


def make_mjx_trial(tm: TrialModel, merged: bool = True) -> MjxTrial:
  """Put a compiled trial model on the default device as an ``MjxTrial``.

  ``merged``: round every hull's sizes up (``collide.rounded_hulls``) and collide all pieces of
  equal hull shapes in one call per collision function (``dggn_jax.sim.collide``: the same
  contacts as MJX's driver; measured, half the compile time, the same steady rate on a GPU,
  1.8x slower steady on CPU); False keeps MJX's per-mesh collision calls.
  """
  m = tm.mj_model
  put = (lambda mm: rounded_hulls(_put_model(mm))) if merged else _put_model
  model = put(m)
  check = model if tm.check_model is m else put(tm.check_model)
  s = tm.settings
  ngeom = m.ngeom
  with merged_collisions() if merged else contextlib.nullcontext():  # contacts sized as stepped
    data0, check_data0 = mjx.make_data(model), mjx.make_data(check)
  return MjxTrial(
      model=model, data0=data0, check_model=check, check_data0=check_data0,
      gripper_qposadr=tm.gripper_qposadr,
      object_qposadr=tm.object_qposadr, finger_geoms=tuple(tm.finger_geoms),
      object_geom_mask=tuple(bool(g in tm.object_geoms) for g in range(ngeom)),
      gripper_geom_mask=tuple(bool(g in tm.gripper_geoms) for g in range(ngeom)),
      finger_travel=float(tm.gripper.finger_travel), close_steps=int(s.close_steps),
      lift_steps=int(s.lift_steps), hold_steps=int(s.hold_steps), lift_height=float(s.lift_height),
      min_object_rise=float(s.min_object_rise), collision_depth=float(s.collision_depth),
      max_speed=float(s.max_speed), merged=bool(merged), early_exit=bool(s.early_exit))


def _contacts(d: mjx.Data):
  c = d._impl.contact  # MJX keeps the contact arrays on its JAX implementation
  return c.dist, c.geom


def _state_ok(d: mjx.Data, max_speed: float) -> jax.Array:
  finite = jnp.all(jnp.isfinite(d.qpos)) & jnp.all(jnp.isfinite(d.qvel))
  return finite & (jnp.max(jnp.abs(d.qvel)) < max_speed)


def _collisions(fn):
  """Run a phase function of ``(mt, ...)`` under ``mt``'s collision driver (merged or MJX's)."""

  @functools.wraps(fn)
  def wrapped(mt: MjxTrial, *args):
    with merged_collisions() if mt.merged else contextlib.nullcontext():
      return fn(mt, *args)

  return wrapped


def trial(mt: MjxTrial, action: jax.Array) -> TrialResult:
  """Run one grasp trial at the 6-DOF action (6,) = (x, y, z, euler xyz), world frame.

  Unbatched: ``jax.jit(jax.vmap(trial, in_axes=(None, 0)))(mt, actions)`` labels a batch.
  A non-finite action is replaced by the parked pose before simulation and reported invalid.
  """
  _check_shape("action", action, (6,))
  return _trial(mt, action)


@struct.dataclass
class TrialState:
  """What a trial carries from its close phase to its lift phase: MuJoCo's physics state, its
  inputs and the solver's warm start (every ``mjx.Data`` field that ``mjx.step`` reads and does
  not recompute), and whether every state so far was finite and slow. Restoring it into the
  template data and stepping on gives the very numbers of an unbroken run (tested)."""
  qpos: jax.Array
  qvel: jax.Array
  act: jax.Array
  ctrl: jax.Array
  mocap_pos: jax.Array
  mocap_quat: jax.Array
  qacc_warmstart: jax.Array
  time: jax.Array
  ok: jax.Array  # bool


# The mjx.Data fields a TrialState carries (all of its fields but ``ok``).
_CARRIED = tuple(f.name for f in dataclasses.fields(TrialState) if f.name != "ok")


def _pose(action):
  """(finite, pos, quat) of an action; a non-finite one becomes the parked pose."""
  action = jnp.asarray(action, jnp.float32)
  finite = jnp.all(jnp.isfinite(action))
  parked = jnp.array(PARK_ACTION, jnp.float32)
  action = jnp.where(finite, action, parked)
  return finite, action[:3], euler_to_quat(action[3:])


def _place(mt: MjxTrial, d, pos, quat):
  ga = mt.gripper_qposadr
  qpos = d.qpos.at[ga:ga + 3].set(pos).at[ga + 3:ga + 7].set(quat)
  return d.replace(qpos=qpos, qvel=jnp.zeros_like(d.qvel), mocap_pos=pos[None],
                   mocap_quat=quat[None], ctrl=jnp.zeros_like(d.ctrl))


def _no_usage(d) -> jax.Array:
  return jnp.zeros(0, jnp.int32)


def _run(mt: MjxTrial, d, ok, targets, usage=_no_usage):
  """Step ``d`` once per mocap target height in ``targets``; ok &= every state finite and slow.
  Also returns the element-wise max over the steps of ``usage(d)`` (an int array; by default
  none: the Warp trial records its contact and constraint use with it)."""

  def step(carry, target_z):
    d, ok, peak = carry
    d = d.replace(mocap_pos=d.mocap_pos.at[0, 2].set(target_z))
    d = mjx.step(mt.model, d)
    return (d, ok & _state_ok(d, mt.max_speed), jnp.maximum(peak, usage(d))), None

  (d, ok, peak), _ = jax.lax.scan(step, (d, ok, jnp.zeros_like(usage(d))), targets)
  return d, ok, peak


def pad_object_contacts(mt: MjxTrial, dist, geom, finger: int) -> jax.Array:
  """Per contact (dist, geom pairs): finger pad ``finger`` touches the object (distance < 0)."""
  obj = jnp.array(mt.object_geom_mask)
  g1, g2 = geom[:, 0], geom[:, 1]
  return (((g1 == finger) & obj[g2]) | ((g2 == finger) & obj[g1])) & (dist < 0.0)


def gripper_penetrations(mt: MjxTrial, dist, geom) -> jax.Array:
  """Per contact: a gripper geom penetrates deeper than ``collision_depth`` (``in_collision``)."""
  grip = jnp.array(mt.gripper_geom_mask)
  return (grip[geom[:, 0]] | grip[geom[:, 1]]) & (dist < -mt.collision_depth)


def _pads_touch_object(mt: MjxTrial, d) -> jax.Array:
  """Both finger pads touch the object (a pad-object contact with distance < 0) in ``d``."""
  dist, geom = _contacts(d)
  return (jnp.any(pad_object_contacts(mt, dist, geom, mt.finger_geoms[0]))
          & jnp.any(pad_object_contacts(mt, dist, geom, mt.finger_geoms[1])))


def placed_check(mt: MjxTrial, action: jax.Array):
  """(finite, data): ``mjx.forward`` of the check model with the open gripper at the action."""
  finite, pos, quat = _pose(action)
  return finite, mjx.forward(mt.check_model, _place(mt, mt.check_data0, pos, quat))


def closed(mt: MjxTrial, action: jax.Array, usage=_no_usage):
  """(data, ok, peak usage) after placing the open gripper and closing for ``close_steps``."""
  _, pos, quat = _pose(action)
  d = _place(mt, mt.data0, pos, quat)
  ok = _state_ok(d, mt.max_speed)
  d = d.replace(ctrl=jnp.full_like(d.ctrl, mt.finger_travel))
  return _run(mt, d, ok, jnp.full((mt.close_steps,), pos[2]), usage)


def lifted(mt: MjxTrial, action: jax.Array, state: TrialState, usage=_no_usage):
  """(data, ok, object rise, peak usage) after restoring ``state``, lifting and holding."""
  _, pos, _ = _pose(action)
  d = mt.data0.replace(**{k: getattr(state, k) for k in _CARRIED})
  z0 = pos[2]
  d, ok, p1 = _run(mt, d, state.ok, z0 + jnp.asarray(lift_profile(mt.lift_steps, mt.lift_height)), usage)
  d, ok, p2 = _run(mt, d, ok, jnp.full((mt.hold_steps,), z0 + mt.lift_height), usage)
  rise = d.qpos[mt.object_qposadr + 2] - mt.data0.qpos[mt.object_qposadr + 2]
  return d, ok, rise, jnp.maximum(p1, p2)


@_collisions
def placement(mt: MjxTrial, action: jax.Array) -> tuple[jax.Array, jax.Array]:
  """Phase 1 (one ``mjx.forward`` of the check model): (finite, in_collision) of the action."""
  finite, d = placed_check(mt, action)
  return finite, jnp.any(gripper_penetrations(mt, *_contacts(d)))


@_collisions
def close_phase(mt: MjxTrial, action: jax.Array) -> tuple[TrialState, jax.Array]:
  """Phase 2: place the open gripper, close for ``close_steps``. Returns the state to lift from
  and whether both pads then touch the object (``engaged``: without it no lift can succeed)."""
  d, ok, _ = closed(mt, action)
  state = TrialState(**{k: getattr(d, k) for k in _CARRIED}, ok=ok)
  return state, _pads_touch_object(mt, d)


@_collisions
def lift_phase(mt: MjxTrial, action: jax.Array, state: TrialState) -> tuple[jax.Array, ...]:
  """Phase 3: from the closed state, lift by ``lift_height`` and hold. Returns (ok, held, rise):
  every state finite and slow (from the start of the trial), both pads on the object at the end,
  the object frame's rise (m)."""
  d, ok, rise, _ = lifted(mt, action, state)
  return ok, _pads_touch_object(mt, d), rise


def outcome(mt: MjxTrial, finite, in_collision, ok, held, rise) -> TrialResult:
  """The trial's result from its phases' findings (see the module docstring)."""
  valid = finite & ok
  rise = jnp.where(valid, rise, 0.0)
  success = valid & ~in_collision & held & (rise >= mt.min_object_rise)
  return TrialResult(success=success, valid=valid, in_collision=in_collision, held=held & valid,
                     object_rise=rise)


def _trial(mt: MjxTrial, action: jax.Array) -> TrialResult:
  finite, in_collision = placement(mt, action)
  state, _ = close_phase(mt, action)
  ok, held, rise = lift_phase(mt, action, state)
  return outcome(mt, finite, in_collision, ok, held, rise)
