"""The pre-grasp image (the gripper drawn into the static scene) against MuJoCo's own ray cast."""

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from dggn_jax import geometry, pregrasp, render
from dggn_jax.models import preprocess_rgbd
from dggn_jax.objects import generators
from dggn_jax.rig import DEFAULT_RIG
from dggn_jax.scene import TABLE_GROUP, VISUAL_GROUP, ObjectPose, scene_spec
from dggn_jax.sim.gripper import GRIPPER_GROUP, GripperSpec, add_gripper

DEPTH_TOL = 1e-5  # m: float32 against MuJoCo's float64 ray-box hits
EDGE_PIXELS = 0.002  # fraction of pixels whose gripper/scene verdict may differ (rays grazing an edge)
POSE = ObjectPose((0.01, -0.02, 0.0), (1.0, 0.0, 0.0, 0.0))
NEAR, FAR = DEFAULT_RIG.near, DEFAULT_RIG.far


def _top_grasp(height, dx=0.0, tilt=0.0):
  """The gripper above the rim, approaching down (+z of the grasp frame = -z world), tilted about x."""
  c, s = np.cos(tilt), np.sin(tilt)
  R = np.diag([1.0, -1.0, -1.0]) @ np.array([[1, 0, 0], [0, c, -s], [0, s, c]])
  T = geometry.make_transform(jnp.asarray(R, jnp.float32), jnp.array([0.01 + dx, -0.02, height - 0.01]))
  return np.asarray(geometry.transform_to_action(T))


@pytest.fixture(scope="module")
def scene():
  asset = generators.mug(np.random.default_rng(3), "mug_test")
  views, projs, _ = render.rig_cameras_np(DEFAULT_RIG, np.random.default_rng(0), np.array([0.0, 0.0, 0.05]))
  model, data, gid = render.render_model(asset, POSE)
  static = [render.render_view(model, data, gid, views[v], projs[v], 128, 128) for v in range(len(views))]
  return asset, views, projs, static


def _mujoco_pregrasp(asset, action, view, proj):
  """Depth, rgb and gripper pixels of the scene with the open gripper added, cast by MuJoCo."""
  T = np.asarray(geometry.action_to_transform(jnp.asarray(action)), np.float64)
  spec = scene_spec(asset, POSE, collision=False, visual=True)
  quat = np.asarray(geometry.mat_to_quat(jnp.asarray(T[:3, :3])), np.float64)
  add_gripper(spec, GripperSpec(), pos=T[:3, 3].tolist(), quat=quat.tolist())
  model = spec.compile()
  data = mujoco.MjData(model)
  mujoco.mj_forward(model, data)
  origin, dirs = render.pixel_rays_np(view, proj, 128, 128)
  vec = dirs.reshape(-1, 3)
  dist, geom, normal = render.cast_rays(model, data, origin, vec, groups=(TABLE_GROUP, VISUAL_GROUP, GRIPPER_GROUP))
  hit = (geom >= 0) & (dist >= 0) & (dist <= FAR)
  depth = np.where(hit, dist, FAR).reshape(128, 128)
  rgb = render.shade(model.geom_rgba[np.where(hit, geom, 0), :3].astype(np.float64), normal, vec, hit,
                     render._light_dir(model)).reshape(128, 128, 3)
  gripper = np.isin(geom, np.flatnonzero(model.geom_group == GRIPPER_GROUP)) & hit
  return depth, rgb, gripper.reshape(128, 128)


@pytest.mark.parametrize("view_index,dx,tilt", [(0, 0.0, 0.0), (11, 0.02, 0.4), (21, -0.03, -0.3), (30, 0.0, 0.9)])
def test_drawn_gripper_equals_a_mujoco_render_with_the_gripper(scene, view_index, dx, tilt):
  asset, views, projs, static = scene
  action = _top_grasp(float(asset.visual_vertices[:, 2].max()), dx, tilt)
  rgb, depth, _ = static[view_index]
  out = np.asarray(jax.jit(pregrasp.draw_gripper)(preprocess_rgbd(rgb, depth, NEAR, FAR), views[view_index],
                                                  projs[view_index], jnp.asarray(action)))
  ref_depth, ref_rgb, ref_gripper = _mujoco_pregrasp(asset, action, views[view_index], projs[view_index])
  drawn = np.any(out != np.asarray(preprocess_rgbd(rgb, depth, NEAR, FAR)), axis=-1)
  assert ref_gripper.sum() > 300  # the gripper is in view and partly occluded or occluding
  assert np.mean(drawn != ref_gripper) <= EDGE_PIXELS
  same = drawn == ref_gripper
  got_depth = (out[..., 3] + 0.5) * (FAR - NEAR) + NEAR
  np.testing.assert_allclose(got_depth[same], ref_depth[same], atol=DEPTH_TOL)
  got_rgb = np.round((out[..., :3] + 0.5) * 255.0)
  assert np.max(np.abs(got_rgb[same] - ref_rgb[same])) <= 1  # 8-bit rounding


def test_a_gripper_behind_the_scene_or_the_camera_draws_nothing(scene):
  asset, views, projs, static = scene
  rgb, depth, _ = static[5]
  x = preprocess_rgbd(rgb, depth, NEAR, FAR)
  under_table = _top_grasp(-0.2)
  back = np.eye(4, dtype=np.float32)
  back[2, 3] = 0.3  # cameras look along -z: 30 cm behind the camera, facing as it does
  behind = np.asarray(geometry.transform_to_action(jnp.asarray(np.linalg.inv(views[5]) @ back)))
  for a in (under_table, behind):
    np.testing.assert_array_equal(pregrasp.draw_gripper(x, views[5], projs[5], jnp.asarray(a)), x)


def test_vmapped_drawing_equals_one_image_at_a_time(scene):
  asset, views, projs, static = scene
  h = float(asset.visual_vertices[:, 2].max())
  vs = [3, 17, 26]
  x = jnp.stack([preprocess_rgbd(static[v][0], static[v][1], NEAR, FAR) for v in vs])
  acts = jnp.asarray(np.stack([_top_grasp(h, 0.01 * i, 0.2 * i) for i in range(3)]), jnp.float32)
  batched = jax.jit(jax.vmap(pregrasp.draw_gripper))(x, views[vs], projs[vs], acts)
  for i, v in enumerate(vs):
    np.testing.assert_allclose(batched[i], pregrasp.draw_gripper(x[i], views[v], projs[v], acts[i]), atol=1e-6)


def test_bad_input_raises(scene):
  _, views, projs, static = scene
  x = preprocess_rgbd(static[0][0], static[0][1], NEAR, FAR)
  a = jnp.zeros(6).at[2].set(0.2)
  with pytest.raises(ValueError, match="vmap"):
    pregrasp.draw_gripper(x[None], views[0], projs[0], a)
  with pytest.raises(ValueError, match="action"):
    pregrasp.draw_gripper(x, views[0], projs[0], a[None])
  with pytest.raises(ValueError, match="rgbd"):
    pregrasp.draw_gripper(x[..., :3], views[0], projs[0], a)
  with pytest.raises(ValueError, match="non-finite"):
    pregrasp.draw_gripper(x, np.full((4, 4), np.nan, np.float32), projs[0], a)
