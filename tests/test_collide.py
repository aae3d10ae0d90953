"""Merged convex collisions (dggn_jax.sim.collide) against MJX's own collision driver."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from dggn_jax.mjx_import import mjx
from dggn_jax.scene import ObjectPose
from dggn_jax.sim import collide
from dggn_jax.sim.model import build_trial_model
from dggn_jax.sim.primitives import bowl_asset
from dggn_jax.sim.settings import LABEL_SETTINGS
from dggn_jax.sim.trial import _put_model

POSE = ObjectPose((0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0))
DIST_ATOL = 1e-5  # m: float32 arithmetic of one collision routine, batched differently
FAR = 0.5  # a contact this far apart is no contact (MJX reports 1.0 for separated pairs)


def _forward(merged: bool):
  def f(m, d):
    if merged:
      with collide.merged_collisions():
        return mjx.forward(m, d)
    return mjx.forward(m, d)
  return jax.jit(f)


def _model(max_geom_pairs=-1, max_plane_pairs=-1, dynamics=False):
  """The bowl's trial: its check model (every gripper pair), or with ``dynamics`` the stepped model
  (no palm contacts; the only one that carries caps)."""
  settings = dataclasses.replace(LABEL_SETTINGS, max_geom_pairs=max_geom_pairs, max_plane_pairs=max_plane_pairs)
  tm = build_trial_model(bowl_asset(segments=8), POSE, settings=settings)
  return tm, collide.rounded_hulls(_put_model(tm.mj_model if dynamics else tm.check_model))


def _placed(tm, m, pos):
  """MJX data with the gripper at ``pos`` (fingers open, upright) in the static scene."""
  with collide.merged_collisions():
    d = mjx.make_data(m)
  qpos = np.array(tm.check_model.qpos0)
  qpos[tm.gripper_qposadr:tm.gripper_qposadr + 3] = pos
  return d.replace(qpos=jnp.asarray(qpos))


GRIPPER_AT = [(0.0, 0.0, 0.08), (0.07, 0.0, 0.06), (0.0, -0.08, 0.05)]  # in, at the rim, beside


@pytest.fixture(scope="module")
def uncapped():
  return _model()


def test_rounded_hulls_pad_counts_to_the_quantum_and_merge_pieces_of_equal_shape(uncapped):
  tm, m = uncapped
  raw = [c for c in collide.hulls(_put_model(tm.check_model)) if c is not None]
  padded = [c for c in collide.hulls(m) if c is not None]
  for a, b in zip(raw, padded):
    (v, f, w, e), (pv, pf, pw, pe) = collide.hull_size(a), collide.hull_size(b)
    assert pw == w and all(0 <= p - n < collide.PAD_QUANTUM and p % collide.PAD_QUANTUM == 0
                           for p, n in ((pv, v), (pf, f), (pe, e)))
  groups = mjx._src.collision_driver._geom_groups(m)
  classes = collide._classes(m, list(groups))
  assert len(classes) < len(groups) / 3  # 9 pieces x (plane, box) -> a few calls


def test_merged_contacts_equal_mjx_contacts_in_mjx_order(uncapped):
  tm, m = uncapped
  assert np.array_equal(collide.make_condim(m), mjx._src.collision_driver.make_condim(m))
  mine, theirs = _forward(True), _forward(False)
  touching = 0
  for pos in GRIPPER_AT:
    d = _placed(tm, m, pos)
    a, b = mine(m, d)._impl.contact, theirs(m, d)._impl.contact
    np.testing.assert_array_equal(np.asarray(a.geom), np.asarray(b.geom))  # same pairs, same order
    np.testing.assert_allclose(np.asarray(a.dist), np.asarray(b.dist), atol=DIST_ATOL)
    np.testing.assert_allclose(np.asarray(a.friction), np.asarray(b.friction))
    near = np.asarray(b.dist) < FAR
    np.testing.assert_allclose(np.asarray(a.frame)[near], np.asarray(b.frame)[near], atol=1e-4)
    touching += int(np.sum(np.asarray(b.dist) < 0))
  assert touching > 0  # the poses do touch the bowl: the comparison is not of empty contacts


def test_broad_phase_cap_keeps_every_touching_contact_and_sizes_the_contacts():
  tm, m = _model(dynamics=True)
  tmc, mc = _model(max_geom_pairs=6, dynamics=True)
  uncut = collide.rounded_hulls(_put_model(tmc.check_model))
  assert len(collide.make_condim(uncut)) > len(collide.make_condim(mc))  # the placement check is not capped
  groups = mjx._src.collision_driver._geom_groups(mc)
  box_mesh = [sum(len(groups[k]) for k in keys) for keys in collide._classes(mc, list(groups))
              if sorted(int(t) for t in keys[0].types) == [6, 7]]  # (box, mesh) classes: pairs each
  assert max(box_mesh) > 6  # the cap bites
  full, capped = collide.make_condim(m), collide.make_condim(mc)
  assert len(full) - len(capped) == 4 * sum(max(0, n - 6) for n in box_mesh)  # 4 contacts a pair
  forward = _forward(True)  # one jitted function: one compile per model, not per pose
  for pos in GRIPPER_AT:
    a = forward(m, _placed(tm, m, pos))._impl.contact
    b = forward(mc, _placed(tmc, mc, pos))._impl.contact
    assert b.dist.shape == (len(capped),)
    key = lambda c: sorted((tuple(g), round(float(x), 5)) for g, x in zip(np.asarray(c.geom), np.asarray(c.dist))
                           if x < 0)
    assert key(a) == key(b)  # every penetrating contact survives the broad phase


def test_mjx_wrapper_shape_is_checked():
  with pytest.raises(RuntimeError, match="collider wrapper"):
    collide._raw(lambda m, d, key, geom: None)


def test_plane_cap_keeps_the_pieces_reaching_lowest():
  k = 4
  tm, m = _model(dynamics=True)
  tmc, mc = _model(max_plane_pairs=k, dynamics=True)
  groups = mjx._src.collision_driver._geom_groups(mc)
  plane_mesh = [sum(len(groups[kk]) for kk in keys) for keys in collide._classes(mc, list(groups))
                if sorted(int(t) for t in keys[0].types) == [0, 7]]
  assert max(plane_mesh) > k  # the cap bites
  assert len(collide.make_condim(m)) - len(collide.make_condim(mc)) == 4 * sum(max(0, n - k) for n in plane_mesh)
  d = _placed(tmc, mc, GRIPPER_AT[0])
  a = tmc.object_qposadr
  tilt = np.deg2rad(25.0)  # tilted about an axis off the sectors' symmetry: distinct heights
  axis = np.array([np.cos(0.3), np.sin(0.3), 0.0])
  qpos = np.array(d.qpos)
  qpos[a + 2] += 0.05
  qpos[a + 3:a + 7] = np.concatenate([[np.cos(tilt / 2)], np.sin(tilt / 2) * axis])
  d = _forward(True)(mc, d.replace(qpos=jnp.asarray(qpos)))
  c = d._impl.contact
  table, rbound = tmc.table_geom, np.asarray(tmc.check_model.geom_rbound)
  big_class = [g for g in tmc.object_geoms if rbound[g] == max(rbound[list(tmc.object_geoms)])]
  height = {g: float(np.asarray(d.geom_xpos)[g, 2] - rbound[g]) for g in big_class}
  lowest = sorted(height, key=height.get)[:k]
  kept = {int(g[1]) for g in np.asarray(c.geom) if g[0] == table and int(g[1]) in height}
  assert kept == set(lowest)
