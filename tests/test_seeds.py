"""Antipodal seed grasps and the appendix's perturbations."""

import math

import numpy as np
import pytest

from dggn_jax.scene import ObjectPose
from dggn_jax.sim.model import build_trial_model
from dggn_jax.sim.primitives import box_asset, bowl_asset, cylinder_asset
from dggn_jax.sim.reference import initial_collision
from dggn_jax.sim.seeds import (POS_STD, ROT_STD, antipodal_pairs, antipodal_seeds, balanced_selection,
                                first_hits, grasp_rotation, perturb, world_mesh)
from dggn_jax.geometry import euler_to_quat, quat_to_mat


def test_first_hits_on_a_box_is_exact():
  a = box_asset(size=(0.05, 0.08, 0.12))
  v, f = np.asarray(a.visual_vertices), np.asarray(a.visual_faces)
  origins = np.array([[-0.5, 0.0, 0.06], [0.0, 0.5, 0.02], [0.0, 0.0, 0.5], [0.5, 0.5, 0.5]])
  dirs = np.array([[1.0, 0, 0], [0, -1.0, 0], [0, 0, -1.0], [1.0, 0, 0]])
  t, face = first_hits(origins, dirs, v, f)
  np.testing.assert_allclose(t[:3], [0.5 - 0.025, 0.5 - 0.04, 0.5 - 0.12], atol=1e-12)
  assert np.isinf(t[3]) and face[3] == -1


@pytest.mark.parametrize("asset", [box_asset(), cylinder_asset(), bowl_asset()], ids=lambda a: a.name)
def test_pairs_are_antipodal(asset):
  pose = ObjectPose((0.03, -0.02, 0.0), (math.cos(0.3), 0.0, 0.0, math.sin(0.3)))
  v, f = world_mesh(asset, pose)
  rng = np.random.default_rng(1)
  p, q, n_p, n_q = antipodal_pairs(v, f, 400, rng, friction=0.5, max_width=0.07)
  assert len(p) > 20
  d = (q - p) / np.linalg.norm(q - p, axis=1, keepdims=True)
  cone = math.cos(math.atan(0.5))
  assert np.all(np.einsum("kd,kd->k", -n_p, d) >= cone - 1e-9)  # p pushes along +d
  assert np.all(np.einsum("kd,kd->k", n_q, d) >= cone - 1e-9)  # q pushes along -d
  w = np.linalg.norm(q - p, axis=1)
  assert np.all((w >= 0.003) & (w <= 0.07))


def test_grasp_rotation_frame():
  R = grasp_rotation(np.array([0.0, 1.0, 0.0]), 0.0)
  np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
  assert np.linalg.det(R) == pytest.approx(1.0)
  np.testing.assert_allclose(R[:, 0], [0, 1, 0], atol=1e-12)
  np.testing.assert_allclose(R[:, 2], [0, 0, -1], atol=1e-12)  # angle 0 approaches from above


def test_seeds_are_antipodal_collision_free_and_from_above_or_side():
  a = cylinder_asset()
  tm = build_trial_model(a, ObjectPose((0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0)))
  seeds = antipodal_seeds(tm, a, 6, np.random.default_rng(2))
  assert seeds.shape == (6, 6)
  for s in seeds:
    R = np.asarray(quat_to_mat(euler_to_quat(np.asarray(s[3:], np.float32))))
    assert R[2, 2] <= math.sin(math.radians(15)) + 1e-5  # approach z: from above or the side
    assert not initial_collision(tm, s)
    x = R[:, 0]
    # the closing axis of a cylinder grasp passes (nearly) through the axis: horizontal chord
    assert abs(x[2]) < 0.35 or np.linalg.norm(s[:2]) < 0.03
  again = antipodal_seeds(tm, a, 6, np.random.default_rng(2))
  np.testing.assert_array_equal(seeds, again)


def test_perturbation_statistics_match_the_appendix():
  seeds = np.array([[0.1, -0.2, 0.3, 0.5, -0.4, 1.0], [0.0, 0.0, 0.1, math.pi, 0.0, 0.0]])
  actions, idx = perturb(seeds, 20000, np.random.default_rng(3))
  assert actions.shape == (40000, 6) and POS_STD == 0.05 and ROT_STD == pytest.approx(math.radians(20))
  np.testing.assert_array_equal(idx[:20000], 0)
  for i in range(2):
    dev = actions[idx == i] - seeds[i]
    np.testing.assert_allclose(dev[:, :3].mean(0), 0.0, atol=2e-3)  # ~6 standard errors
    np.testing.assert_allclose(dev[:, 3:].mean(0), 0.0, atol=0.015)
    np.testing.assert_allclose(dev[:, :3].std(0), 0.05, rtol=0.03)
    np.testing.assert_allclose(np.degrees(dev[:, 3:].std(0)), 20.0, rtol=0.03)
  with pytest.raises(ValueError, match="seeds"):
    perturb(np.zeros(6), 10, np.random.default_rng(0))


def test_balanced_selection_is_half_successes_and_drops_poor_seeds():
  rng = np.random.default_rng(4)
  seed_index = np.repeat(np.arange(3), 300)
  success = np.zeros(900, bool)
  success[:120] = True  # seed 0: 120 successes
  success[300:340] = True  # seed 1: only 40 successes -> dropped
  success[600:900] = rng.random(300) < 0.5  # seed 2: ~150
  valid = np.ones(900, bool)
  valid[5] = False
  idx, dropped = balanced_selection(success, valid, seed_index, 100, rng)
  assert list(dropped) == [1]
  assert len(idx) == 200 and valid[idx].all()
  for s in (0, 2):
    sel = idx[seed_index[idx] == s]
    assert len(sel) == 100 and success[sel].sum() == 50


def _scene(category: str, seed: int):
  """A generated object of ``category`` in its first scene, on the labelling settings' trial model."""
  from dggn_jax.objects.generators import generate_object
  from dggn_jax.scenes import sample_scene
  from dggn_jax.sim.settings import LABEL_SETTINGS
  asset = generate_object(category, seed, name=f"{category}_{seed}")
  pose, _ = sample_scene(asset, np.random.default_rng(seed))
  return asset, build_trial_model(asset, pose, settings=LABEL_SETTINGS)


def test_verified_seeds_succeed_unperturbed_and_the_rejected_are_counted():
  from dggn_jax.sim.reference import reference_trials
  from dggn_jax.sim.seeds import verified_seeds
  asset, tm = _scene("teapot", 0)  # most teapot candidates fail unperturbed (handles, knob, spout)
  seeds, counts = verified_seeds(tm, asset, 2, np.random.default_rng(0))
  assert len(seeds) >= 1
  assert reference_trials(tm, seeds)["success"].all()  # each kept seed, run again, succeeds
  assert counts["seeds_unverified"] > 0  # the test would not notice a missing check otherwise
  assert counts["seed_candidates"] >= len(seeds) + counts["seeds_unverified"]
  again, counts_again = verified_seeds(tm, asset, 2, np.random.default_rng(0), processes=2)
  np.testing.assert_array_equal(seeds, again)  # one rng, one answer, whatever the process count
  assert counts == counts_again


def test_a_plate_gets_collision_free_rim_pinches_from_above():
  from dggn_jax.sim.seeds import top_pinch_seeds
  asset, tm = _scene("plate", 1)
  seeds = top_pinch_seeds(tm, asset, 8, np.random.default_rng(0))
  assert len(seeds) == 8
  centre = np.asarray(tm.settled_pose.pos)
  radius = float(np.max(np.linalg.norm(np.asarray(asset.visual_vertices)[:, :2], axis=1)))
  for s in seeds:
    assert not initial_collision(tm, s)
    R = np.asarray(quat_to_mat(euler_to_quat(np.asarray(s[3:], np.float32))))
    np.testing.assert_allclose(R[:, 2], [0, 0, -1], atol=1e-5)  # straight down
    assert abs(R[2, 0]) < 1e-5  # a horizontal closing axis
    # the pads straddle the rim: the grasp centre is within half an opening of the plate's edge
    assert np.linalg.norm(s[:2] - centre[:2]) > radius - 0.5 * tm.gripper.max_opening
    assert s[2] - 0.5 * tm.gripper.finger_length > -0.001  # and the fingertips above the table
