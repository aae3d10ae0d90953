"""The MJX grasp trial against C MuJoCo on the same model, and its outcome definitions."""

import math

import numpy as np
import pytest

from dggn_jax.scene import ObjectPose
from dggn_jax.sim.gripper import GripperSpec
from dggn_jax.sim.label import BatchLabeller
from dggn_jax.sim.model import build_trial_model
from dggn_jax.sim.primitives import box_asset
from dggn_jax.sim.reference import ReferencePool, reference_trials, run_reference
from dggn_jax.sim.seeds import antipodal_seeds, perturb
from dggn_jax.sim.settings import TrialSettings
from dggn_jax.sim.trial import make_mjx_trial

# Short phases and 10 solver iterations keep CI fast; MJX and C use the very same settings.
SETTINGS = TrialSettings(iterations=10, ls_iterations=10, close_time=0.15, lift_time=0.25,
                         hold_time=0.05)
BATCH = 32
BOX = box_asset(size=(0.05, 0.08, 0.12))
GOOD = [0.0, 0.0, 0.10, math.pi, 0.0, 0.0]  # top-down, closing across the 5 cm side, pads centred
MIN_AGREEMENT = 0.95


@pytest.fixture(scope="module")
def box_trials():
  tm = build_trial_model(BOX, ObjectPose((0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0)), settings=SETTINGS)
  rng = np.random.default_rng(0)
  seeds = antipodal_seeds(tm, BOX, 4, rng)
  near, _ = perturb(seeds, 6, rng, pos_std=0.01, rot_std=math.radians(5))
  fixed = np.array([
      GOOD,
      [0.20, 0.0, 0.10, math.pi, 0.0, 0.0],  # 20 cm away: closes on air
      [np.nan] * 6,  # non-finite input
      [0.0, 0.0, 0.03, math.pi, 0.0, 0.0],  # palm and pads driven into the box and table
      [0.0, 0.0, 0.09, math.pi, 0.0, 0.0],  # 1 cm too deep: the palm sinks 5 mm into the box top
      [0.0, 0.0, 0.10, math.pi, 0.0, np.inf],
      [0.0, 0.0, -0.05, 0.0, 0.0, 0.0],  # under the table
      [0.0, 0.0, 0.06, math.pi / 2, math.pi / 2, 0.0],  # side grasp across the 5 cm side
  ])
  actions = np.concatenate([fixed, near])[:BATCH].astype(np.float32)
  mjx = BatchLabeller(make_mjx_trial(tm), BATCH)(actions)
  ref = reference_trials(tm, actions)
  return tm, actions, mjx, ref


def test_gripper_spec_roundtrip_and_validation():
  g = GripperSpec()
  assert GripperSpec.from_dict(g.to_dict()) == g
  assert g.finger_travel == pytest.approx(0.04)
  with pytest.raises(ValueError, match="max_opening"):
    GripperSpec(max_opening=-1.0)
  with pytest.raises(ValueError, match="unknown"):
    GripperSpec.from_dict({"nope": 1})


def test_settings_validation_and_steps():
  s = TrialSettings()
  assert (s.close_steps, s.lift_steps, s.hold_steps) == (125, 200, 50)
  assert TrialSettings.from_dict(s.to_dict()) == s
  with pytest.raises(ValueError, match="solver"):
    TrialSettings(solver="pgs")
  with pytest.raises(ValueError, match="lift_height"):
    TrialSettings(lift_height=0.05, min_object_rise=0.02)
  with pytest.raises(ValueError, match="max_plane_pairs"):
    TrialSettings(max_plane_pairs=0)


def test_static_scene_is_at_rest(box_trials):
  tm = box_trials[0]
  assert abs(tm.settled_pose.pos[2]) < 2e-3  # resting on the table, barely sunk in
  assert tm.object_geoms and len(tm.gripper_geoms) == 3


def test_good_grasp_succeeds_far_grasp_fails(box_trials):
  _, _, mjx, ref = box_trials
  for r in (mjx, ref):
    assert r["success"][0] and r["held"][0] and not r["in_collision"][0]
    assert r["object_rise"][0] > 0.9 * SETTINGS.lift_height
    assert not r["success"][1] and not r["held"][1] and not r["in_collision"][1]
    assert abs(r["object_rise"][1]) < 1e-3
    assert r["success"][7]


def test_non_finite_input_is_invalid_never_success(box_trials):
  _, _, mjx, ref = box_trials
  for r in (mjx, ref):
    assert not r["valid"][2] and not r["success"][2]
    assert not r["valid"][5] and not r["success"][5]
  assert np.all(mjx["valid"][[0, 1, 7]])


def test_start_in_collision_is_flagged_and_fails(box_trials):
  _, _, mjx, ref = box_trials
  for r in (mjx, ref):
    assert np.all(r["in_collision"][[3, 4, 6]])
    assert not np.any(r["success"][[3, 4, 6]])
  assert not np.any(mjx["success"] & mjx["in_collision"])


def test_mjx_agrees_with_c_mujoco(box_trials):
  _, _, mjx, ref = box_trials
  agree = np.mean(mjx["success"] == ref["success"])
  assert 0.2 < np.mean(ref["success"]) < 0.9, "the sample must hold successes and failures"
  assert agree >= MIN_AGREEMENT, (agree, mjx["success"], ref["success"])
  assert np.mean(mjx["in_collision"] == ref["in_collision"]) == 1.0


@pytest.mark.slow
def test_multiprocessing_reference_equals_serial(box_trials):
  tm, actions, _, ref = box_trials
  par = run_reference(tm, actions[:12], processes=2, chunk=4)
  for k in ("success", "valid", "in_collision", "held"):
    np.testing.assert_array_equal(par[k], ref[k][:12])
  with ReferencePool(tm, 2, chunk=3) as pool:  # a pool kept up: calls in any order, any size
    assert pool.startup_s > 0
    back = pool(actions[11::-1])
    none = pool(np.zeros((0, 6)))
    with pytest.raises(ValueError, match=r"\(N, 6\)"):
      pool(actions[:4, :5])
  for k in ("success", "valid", "in_collision", "held"):
    np.testing.assert_array_equal(back[k], ref[k][11::-1])
    assert none[k].shape == (0,)


def _stepped_trial(tm, action):
  """The C trial stepped from Python one ``mj_step`` at a time, checking the state after each step:
  the independent reference for the rollout-based ``reference_trial`` (bit-identical physics)."""
  import mujoco
  from dggn_jax.sim.model import PARK_ACTION
  from dggn_jax.sim.reference import _place, contacts, initial_collision
  from dggn_jax.sim.model import lift_profile
  m, s = tm.mj_model, tm.settings
  data = mujoco.MjData(m)
  action = np.asarray(action, np.float64)
  finite = bool(np.all(np.isfinite(action)))
  in_collision = initial_collision(tm, action if finite else np.array(PARK_ACTION))
  out = {"success": False, "valid": False, "in_collision": in_collision, "held": False,
         "object_rise": 0.0}
  if not finite:
    return out
  if s.early_exit and in_collision:
    return dict(out, valid=True)

  def pads():
    dist, geom = contacts(data)
    hit = [np.any((((geom[:, 0] == f) & np.isin(geom[:, 1], tm.object_geoms))
                   | ((geom[:, 1] == f) & np.isin(geom[:, 0], tm.object_geoms))) & (dist < 0))
           for f in tm.finger_geoms]
    return bool(hit[0] and hit[1])

  _place(tm, m, data, action)
  data.ctrl[:] = tm.gripper.finger_travel
  z0 = float(action[2])  # the lift profile is float32 (as MJX's), so z0 + it is float32 too
  z = np.concatenate([np.full(s.close_steps, z0), z0 + lift_profile(s.lift_steps, s.lift_height),
                      np.full(s.hold_steps, z0 + s.lift_height)])
  for i in range(s.total_steps):
    if s.early_exit and i == s.close_steps and not pads():
      return dict(out, valid=True)
    data.mocap_pos[0, 2] = z[i]
    mujoco.mj_step(m, data)
    if not (np.isfinite(data.qpos).all() and np.isfinite(data.qvel).all()
            and np.abs(data.qvel).max() < s.max_speed):
      return out
  rise = float(data.qpos[tm.object_qposadr + 2] - m.qpos0[tm.object_qposadr + 2])
  held = pads()
  return {"success": held and not in_collision and rise >= s.min_object_rise, "valid": True,
          "in_collision": in_collision, "held": held, "object_rise": rise}


@pytest.mark.parametrize("early_exit", [False, True])
def test_rollout_reference_equals_stepping_from_python(box_trials, early_exit):
  tm, actions, _, ref = box_trials
  if early_exit:
    tm = build_trial_model(BOX, ObjectPose((0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0)),
                           settings=SETTINGS.replace(early_exit=True))
    ref = reference_trials(tm, actions[:16])
  rows = [_stepped_trial(tm, a) for a in actions[:16].astype(np.float64)]
  for k in ref:  # exactly: the same mj_step calls on the same numbers
    np.testing.assert_array_equal(ref[k][:16], np.array([r[k] for r in rows]), err_msg=k)
  assert ref["success"][:16].any() and not ref["success"][:16].all()
