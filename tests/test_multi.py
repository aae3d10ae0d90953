"""Multi-scene MJX labelling: one program for several scenes, hull padding leaves labels unchanged."""

import math

import numpy as np
import pytest

from dggn_jax.scene import ObjectPose
from dggn_jax.sim.label import BatchLabeller
from dggn_jax.sim.model import build_trial_model
from dggn_jax.sim.collide import PAD_QUANTUM, hulls, pad_hull, with_hulls
from dggn_jax.sim.multi import (MultiSceneLabeller, group_by_structure, hull_sizes, pad_hulls, pad_targets,
                                structure_key)
from dggn_jax.sim.primitives import box_asset, cylinder_asset
from dggn_jax.sim.seeds import antipodal_seeds, perturb
from dggn_jax.sim.trial import make_mjx_trial

from dggn_jax.sim.reference import reference_trials

from test_sim import BATCH, BOX, SETTINGS, box_trials  # noqa: F401 (a fixture) - one compiled per-scene trial serves both files in one process

POSE = ObjectPose((0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0))


def _grasps(tm, asset, n, seed):
  rng = np.random.default_rng(seed)
  seeds = antipodal_seeds(tm, asset, 3, rng)
  near, _ = perturb(seeds, n // len(seeds) + 1, rng, pos_std=0.01, rot_std=math.radians(5))
  return near[:n].astype(np.float32)


def _enlarged(mt, extra=3):
  """The trial with every hull given ``extra`` repeated vertices, faces and edges."""
  padded = [None if c is None else pad_hull(c, c.vert.shape[0] + extra, c.face.shape[0] + extra,
                                            c.face.shape[1] + 1, c.edge.shape[0] + extra)
            for c in hulls(mt.model)]
  model = with_hulls(mt.model, padded)
  return mt.replace(model=model, check_model=model)


@pytest.fixture(scope="module")
def scenes():
  a, b = box_asset(size=(0.05, 0.08, 0.12)), box_asset(size=(0.04, 0.06, 0.10), name="box2")
  out = []
  for asset, n, seed in ((a, 20, 0), (b, 13, 1)):
    tm = build_trial_model(asset, POSE, settings=SETTINGS)
    out.append((tm, make_mjx_trial(tm), _grasps(tm, asset, n, seed)))
  return out


@pytest.fixture(scope="module")
def per_scene(scenes):
  """Each scene's grasps labelled by its own BatchLabeller (unpadded model): the reference of
  the multi-scene tests, computed once."""
  return [BatchLabeller(mt, BATCH)(acts) for _, mt, acts in scenes]


def test_objects_with_different_meshes_share_a_structure_and_padding_reaches_the_largest(scenes):
  (_, ma, _), (_, mb, _) = scenes
  assert structure_key(ma) == structure_key(mb)
  big = _enlarged(mb)
  assert structure_key(big) == structure_key(ma)  # hull sizes are not part of the key
  padded = pad_hulls([ma, big])
  assert hull_sizes(padded[0]) == hull_sizes(padded[1]) == pad_targets([ma, big])
  for got, need in zip(hull_sizes(padded[0])[0], hull_sizes(big)[0]):  # the largest, rounded up
    if need is not None:
      assert all(g >= n and g - n < PAD_QUANTUM for g, n in zip(got, need))
      assert got[0] % PAD_QUANTUM == got[1] % PAD_QUANTUM == got[3] % PAD_QUANTUM == 0
  floor = pad_targets([big], pad_targets([ma, big]))
  assert floor == pad_targets([ma, big]) and pad_targets([ma], floor) == floor  # sticky
  cyl = make_mjx_trial(build_trial_model(cylinder_asset(), POSE, settings=SETTINGS))
  assert structure_key(cyl) == structure_key(ma)  # one convex piece each
  with pytest.raises(ValueError, match="structure_key"):
    pad_hulls([ma, make_mjx_trial(build_trial_model(
        __import__("dggn_jax.sim.primitives", fromlist=["bowl_asset"]).bowl_asset(), POSE,
        settings=SETTINGS))])


def test_multi_scene_labels_equal_per_scene_labels_with_padded_hulls(scenes, per_scene):
  """Two scenes, one with enlarged hulls, packed 8 grasps a row, 3 rows a call: every field equals
  the per-scene BatchLabeller's (unpadded model) result."""
  (_, ma, acts_a), (_, mb, acts_b) = scenes
  ref = per_scene
  labeller = MultiSceneLabeller(row_size=8, rows_per_call=3)
  out = labeller([ma, _enlarged(mb)], [acts_a, acts_b])
  assert labeller.calls == 2  # ceil(20/8) + ceil(13/8) = 5 rows -> 2 calls of 3 rows
  assert len(labeller.programs) == 1
  for r, o, n in zip(ref, out, (20, 13)):
    for k in ("success", "valid", "in_collision", "held"):
      assert o[k].shape == (n,)
      np.testing.assert_array_equal(o[k], r[k], err_msg=k)
    np.testing.assert_allclose(o["object_rise"], r["object_rise"], atol=1e-4)
  assert any(r["success"].any() for r in ref)  # the check is not vacuous
  # A later group of the same structure with smaller hulls (a later stage's labeller: the test
  # scenes after the training scenes) is padded as the first was and reuses its program.
  later = MultiSceneLabeller(row_size=8, rows_per_call=3)
  again = later([mb], [acts_b])
  assert later.log[0]["new_program"] is False
  np.testing.assert_array_equal(again[0]["success"], ref[1]["success"])


def test_multi_scene_labeller_checks_its_input(scenes):
  (_, ma, acts_a), _ = scenes
  labeller = MultiSceneLabeller(row_size=8, rows_per_call=3)
  with pytest.raises(ValueError, match="trials but"):
    labeller([ma], [acts_a, acts_a])
  with pytest.raises(ValueError, match=r"\(N, 6\)"):
    labeller([ma], [acts_a[:, :5]])
  with pytest.raises(ValueError, match="row_size"):
    MultiSceneLabeller(row_size=0)
  empty = labeller([ma], [np.zeros((0, 6), np.float32)])
  assert empty[0]["success"].shape == (0,)
  assert group_by_structure([ma, ma]) == [[0, 1]]


def test_scene_executor_runs_interleaved_scenes_in_one_batch(scenes, per_scene):
  """Planning's executor on MJX: rows of two scenes in any order, same labels as per scene."""
  from dggn_jax.sim.executor import SceneExecutor
  from dggn_jax.sim.primitives import box_asset as box
  (_, _, acts_a), (_, _, acts_b) = scenes
  ref_a, ref_b = per_scene[0]["success"], per_scene[1]["success"]
  ex = SceneExecutor([("a", box(size=(0.05, 0.08, 0.12)), POSE),
                      ("b", box(size=(0.04, 0.06, 0.10), name="box2"), POSE)], SETTINGS,
                     backend="mjx", batch_size=24, row_size=8)  # the program of the test above
  order = np.random.default_rng(3).permutation(33)
  scene = np.r_[np.zeros(20, int), np.ones(13, int)][order]
  actions = np.concatenate([acts_a, acts_b])[order]
  np.testing.assert_array_equal(ex(scene, actions), np.r_[ref_a, ref_b][order])


def test_scene_executor_on_c_mujoco_pool_equals_serial_trials(scenes):
  """Planning's executor on C MuJoCo: rows of two scenes interleaved go to one pool of worker
  processes kept for the executor's life, and come back as the serial trials of each scene."""
  from dggn_jax.sim.executor import SceneExecutor
  from dggn_jax.sim.primitives import box_asset as box
  (tm_a, _, acts_a), (tm_b, _, acts_b) = scenes
  ref = np.r_[reference_trials(tm_a, acts_a)["success"], reference_trials(tm_b, acts_b)["success"]]
  order = np.random.default_rng(4).permutation(len(ref))
  scene = np.r_[np.zeros(len(acts_a), int), np.ones(len(acts_b), int)][order]
  actions = np.concatenate([acts_a, acts_b])[order]
  with SceneExecutor([("a", box(size=(0.05, 0.08, 0.12)), POSE),
                      ("b", box(size=(0.04, 0.06, 0.10), name="box2"), POSE)], SETTINGS,
                     backend="mujoco", processes=2) as ex:
    assert ex.pool_startup_s is None
    ex.start()  # in the background: the first call below waits for it
    ex.start()  # (once)
    big = np.tile(actions, (2, 1))  # >= the pool's minimum rows
    np.testing.assert_array_equal(ex(np.tile(scene, 2), big), np.tile(ref[order], 2))
    np.testing.assert_array_equal(ex(scene[:5], actions[:5]), ref[order][:5])  # in-process
    assert ex._pool is not None and ex.pool_startup_s > 0
  assert ex._pool is None


def test_filler_pieces_make_one_structure_and_change_no_label(scenes, per_scene):
  """piece_bins: 7- and 9-piece bowls padded to 12 pieces share a structure; a filler changes
  neither C MuJoCo's labels nor MJX's (box with one filler, rows of the multi-scene program)."""
  from dggn_jax.sim.primitives import bowl_asset
  from dggn_jax.sim.reference import reference_trials
  binned = SETTINGS.replace(piece_bins=(2, 12))
  bowls = [make_mjx_trial(build_trial_model(bowl_asset(segments=n), POSE, settings=binned)) for n in (6, 8)]
  assert len(hull_sizes(bowls[0])[0]) == len(hull_sizes(bowls[1])[0]) == 12
  assert structure_key(bowls[0]) == structure_key(bowls[1])
  (tm, _, acts), _ = scenes
  tm_f = build_trial_model(box_asset(size=(0.05, 0.08, 0.12)), POSE, settings=binned)
  assert tm_f.mj_model.ngeom == tm.mj_model.ngeom + 1
  np.testing.assert_allclose(tm_f.settled_pose.pos, tm.settled_pose.pos, atol=1e-9)
  ref, ref_f = reference_trials(tm, acts), reference_trials(tm_f, acts)
  for k in ("success", "valid", "in_collision"):
    np.testing.assert_array_equal(ref_f[k], ref[k], err_msg=k)
  out = MultiSceneLabeller(row_size=8, rows_per_call=3)([make_mjx_trial(tm_f)], [acts])[0]
  np.testing.assert_array_equal(out["success"], per_scene[0]["success"])
  with pytest.raises(ValueError, match="piece_bins"):
    SETTINGS.replace(piece_bins=(12, 8))


def test_early_exit_drops_decided_trials_and_keeps_the_labels(box_trials, scenes, per_scene):
  """TrialSettings.early_exit, two scenes packed 8 grasps a row: placement for all, close for the
  poses not in collision, lift for the grasps whose pads both touch: the labels of the full
  trial (MJX and C alike), and every lifted grasp's fields equal the full trial's."""
  tm, actions, full_a, ref_a = box_trials
  acts_b = scenes[1][2]
  exiting = SETTINGS.replace(early_exit=True)
  ma_e = make_mjx_trial(build_trial_model(BOX, POSE, settings=exiting))
  mb_e = make_mjx_trial(build_trial_model(box_asset(size=(0.04, 0.06, 0.10), name="box2"), POSE,
                                          settings=exiting))
  labeller = MultiSceneLabeller(row_size=8, rows_per_call=3)
  out = labeller([ma_e, mb_e], [actions, acts_b])
  full = [full_a, per_scene[1]]
  for o, f in zip(out, full):
    np.testing.assert_array_equal(o["success"], f["success"])
    np.testing.assert_array_equal(o["in_collision"], f["in_collision"])
    np.testing.assert_array_equal(o["held"] & ~f["held"], False)  # held only where it was held
    # other batch shapes round differently, and 200 contact steps amplify it (seen: 0.3 mm)
    np.testing.assert_allclose(o["object_rise"][o["held"]], f["object_rise"][o["held"]], atol=1e-3)
  sim = labeller.log[-1]["simulated"]
  assert sim["placement"] == len(actions) + len(acts_b)
  assert 0 < sim["lift"] < sim["close"] < sim["placement"]  # both cuts happened
  assert sum(int(o["success"].sum()) for o in out) > 0
  # C MuJoCo with the same settings stops the same trials and gives the full reference's labels.
  c_e = reference_trials(build_trial_model(BOX, POSE, settings=exiting), actions)
  np.testing.assert_array_equal(c_e["success"], ref_a["success"])
