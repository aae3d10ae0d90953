"""DGGN and the baseline: shapes, the ablation built from one config, frozen shape net in stage 2."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from dggn_jax.models import ModelConfig, build, parameter_count
from dggn_jax.models.networks import apply
from dggn_jax.sim.gripper import GripperSpec

# pregrasp="scene": these unit tests feed the networks directly, without projection matrices (the
# default, "gripper", has its own tests below and in test_plan_eval / test_pregrasp).
TINY = ModelConfig(pregrasp="scene", image_size=32, shape_widths=(8, 16, 16), state_widths=(8, 16, 16),
                   decoder_widths=(16, 8, 8), identity_dim=32, state_dim=16, local_widths=(8, 8),
                   local_dim=8, hidden_dim=16, num_samples=8,
                   gripper_camera={"height": 16, "width": 16, "fovy_deg": 60.0, "standoff": 0.1,
                                   "near": 0.02, "far": 0.3})


def _batch(b=2, seed=0):
  rng = np.random.default_rng(seed)
  rgbd = jnp.asarray(rng.uniform(-0.5, 0.5, (b, 32, 32, 4)), jnp.float32)
  view = jnp.tile(jnp.eye(4), (b, 1, 1)).at[:, 2, 3].set(-0.4)
  action = jnp.asarray(np.c_[rng.normal(0, 0.03, (b, 3)) + [0, 0, 0.15], rng.normal(0, 1, (b, 3))],
                       jnp.float32)
  return rgbd, view, action


def test_shapes_of_both_models():
  rgbd, view, action = _batch()
  gd, params = build(TINY)

  @jax.jit
  def run(p):
    occ = apply(gd, p, "shape", rgbd[:, None], view[:, None])
    return apply(gd, p, "predict", rgbd, view, action), occ, apply(gd, p, "local_view", occ, action)

  logits, occ, local = run(params)
  assert logits.shape == (2,)
  assert occ.shape == (2, 32, 32, 32) and float(occ.min()) >= 0 and float(occ.max()) <= 1
  assert local.shape == (2, 16, 16, 2)
  gdb, pb = build(dataclasses.replace(TINY, use_geometry=False))
  assert jax.jit(lambda p: apply(gdb, p, "predict", rgbd, view, action))(pb).shape == (2,)
  # the abstract build (restore targets, graphdef-only callers): the same graph, shapes and dtypes
  gda, abstract = build(TINY, abstract=True)
  assert gda == gd
  assert jax.tree.map(lambda x: (x.shape, x.dtype), abstract) == jax.tree.map(lambda x: (x.shape, x.dtype), params)
  assert all(isinstance(x, jax.ShapeDtypeStruct) for x in jax.tree.leaves(abstract))
  # parameter counts: the same for real and abstract params, and the sum of every leaf's size
  sizes = [x.size for x in jax.tree.leaves(params)]
  assert parameter_count(abstract) == parameter_count(params) == sum(sizes) > 0
  assert parameter_count(pb) < parameter_count(params)  # the baseline has no shape network


def test_baseline_is_dggn_without_geometry():
  _, params = build(TINY)
  _, base = build(dataclasses.replace(TINY, use_geometry=False))
  assert "shape" in params and "shape" not in base
  # the state encoder is the same module with the same parameter shapes
  s1 = jax.tree.map(jnp.shape, params["outcome"]["state"])
  s2 = jax.tree.map(jnp.shape, base["outcome"]["state"])
  assert s1 == s2


def test_identity_is_the_mean_over_views():
  rgbd, view, _ = _batch(3)
  gd, params = build(TINY)
  both = apply(gd, params, "shape.encode", jnp.stack([rgbd[:1], rgbd[1:2]], 1)[0][None].reshape(1, 2, 32, 32, 4),
               jnp.stack([view[0], view[1]])[None])
  one = apply(gd, params, "shape.encode", rgbd[:2, None], view[:2, None])
  np.testing.assert_allclose(both[0], one.mean(0), rtol=1e-4, atol=1e-5)


def test_frozen_shape_gets_no_gradient_and_joint_does():
  rgbd, view, action = _batch()
  gd, params = build(TINY)

  def loss(p, freeze):
    return jnp.mean(apply(gd, p, "predict", rgbd, view, action, freeze_shape=freeze) ** 2)

  g_frozen = jax.jit(jax.grad(loss), static_argnums=1)(params, True)
  g_joint = jax.jit(jax.grad(loss), static_argnums=1)(params, False)
  norm = lambda t: float(sum(jnp.sum(jnp.abs(x)) for x in jax.tree.leaves(t)))
  assert norm(g_frozen["shape"]) == 0.0 and norm(g_frozen["outcome"]) > 0
  assert norm(g_joint["shape"]) > 0


def test_bfloat16_compute_runs_and_config_roundtrips():
  cfg = dataclasses.replace(TINY, dtype="bfloat16")
  gd, params = build(cfg)
  rgbd, view, action = _batch()
  out = jax.jit(lambda p: apply(gd, p, "predict", rgbd, view, action))(params)
  assert out.dtype == jnp.float32 and bool(jnp.all(jnp.isfinite(out)))
  assert ModelConfig.from_dict(cfg.to_dict()) == cfg


def test_bad_configs_raise():
  with pytest.raises(ValueError, match="grid resolution"):
    ModelConfig(decoder_widths=(8, 8))
  with pytest.raises(ValueError, match="depth_mode"):
    ModelConfig(depth_mode="soft")
  with pytest.raises(ValueError, match="unknown model config"):
    ModelConfig.from_dict({"widthz": 3})
  with pytest.raises(ValueError, match="action_frame"):
    ModelConfig(action_frame="gripper")
  with pytest.raises(ValueError, match="pregrasp"):
    ModelConfig(pregrasp="render")


def test_camera_frame_actions_ignore_a_rigid_motion_of_scene_and_camera():
  """action_frame="camera": moving the world (grasp and camera together) rigidly changes nothing."""
  from dggn_jax import geometry
  from dggn_jax.models.networks import action_features
  _, view, action = _batch(b=3, seed=1)
  view = view @ jax.vmap(geometry.action_to_transform)(jnp.asarray([[0.1, -0.2, 0.05, 0.3, -0.2, 1.0]] * 3))
  G = geometry.action_to_transform(jnp.asarray([0.3, 0.1, -0.05, 0.4, 0.2, -0.7]))
  moved = jax.vmap(lambda a: geometry.transform_to_action(G @ geometry.action_to_transform(a)))(action)
  moved_view = view @ jnp.linalg.inv(G)
  np.testing.assert_allclose(action_features(moved, moved_view), action_features(action, view), atol=1e-5)
  assert not np.allclose(action_features(moved), action_features(action), atol=1e-3)  # world frame moves
  # The camera-frame network is the world-frame one (same parameters) fed the camera-frame pose.
  world = dataclasses.replace(TINY, use_geometry=False)
  gd, params = build(dataclasses.replace(world, action_frame="camera"))
  gd_w, params_w = build(world)
  rgbd = _batch(b=3)[0]
  in_cam = jax.vmap(lambda v, a: geometry.transform_to_action(v @ geometry.action_to_transform(a)))(view, action)
  np.testing.assert_allclose(apply(gd, params, "predict", rgbd, view, action),
                             apply(gd_w, params_w, "predict", rgbd, view, in_cam), rtol=1e-4, atol=1e-5)
  assert not np.allclose(apply(gd_w, params_w, "predict", rgbd, view, action),
                         apply(gd_w, params_w, "predict", rgbd, view, in_cam), atol=1e-5)


# later fields: what configs had before them, and another value of each
EARLIER = {"action_frame": "world", "pregrasp": "scene", "gripper": GripperSpec().to_dict()}
LATER = {"action_frame": "camera", "pregrasp": "gripper", "gripper": GripperSpec(max_opening=0.1).to_dict()}


def test_configs_without_later_fields_still_match_their_checkpoints():
  """A config stored before action_frame and pregrasp existed (every other field) still reads as
  the model it was (static scene, world-frame actions), both ways; with another value each field is
  stored and changes the model hash, and the default draws the gripper (a new hash)."""
  earlier = dataclasses.replace(TINY, **EARLIER)
  old = {k: v for k, v in dataclasses.asdict(earlier).items() if k not in EARLIER}
  assert earlier.to_dict() == old and ModelConfig.from_dict(old) == earlier
  assert ModelConfig().pregrasp == "gripper" and ModelConfig().to_dict()["pregrasp"] == "gripper"
  from dggn_jax.recipe import load_recipe
  r = load_recipe("quickstart")
  r_old = dataclasses.replace(r, model=dataclasses.replace(r.model, **EARLIER))
  import hashlib, json
  before = {k: v for k, v in dataclasses.asdict(r_old.model).items() if k not in EARLIER}
  blob = json.dumps(before, sort_keys=True, default=str).encode()  # how the hash was taken before
  assert r_old.section_hash("model") == hashlib.sha256(blob).hexdigest()[:16]  # old caches still match
  for field, value in LATER.items():
    cfg = dataclasses.replace(earlier, **{field: value})
    assert cfg.to_dict()[field] == value and ModelConfig.from_dict(cfg.to_dict()) == cfg
    assert cfg.shape_part() == earlier.shape_part() != dataclasses.replace(TINY, num_samples=4).shape_part()
    assert r_old.section_hash("model") != dataclasses.replace(r_old, model=dataclasses.replace(
        r_old.model, **{field: value})).section_hash("model")


def test_gripper_pregrasp_net_is_the_scene_net_fed_the_drawn_image():
  """pregrasp="gripper": the same parameters as the scene model, and the state encoder sees the
  image with the gripper drawn in (so different logits); it needs the projection matrices."""
  from dggn_jax import geometry, pregrasp
  b = 3
  rgbd, _, _ = _batch(b)
  rgbd = rgbd.at[..., 3].set(0.5)  # the scene at Z_far: wherever the gripper is seen, it is drawn
  eye = jnp.array([0.3, -0.2, 0.3])
  view = jnp.tile(geometry.invert_transform(geometry.look_at(eye, jnp.zeros(3))), (b, 1, 1))
  proj = jnp.tile(geometry.perspective(1.0, 1.0, 0.1, 0.8), (b, 1, 1))
  R = geometry.look_at(eye, jnp.zeros(3))[:3, :3] @ jnp.diag(jnp.array([1.0, -1.0, -1.0]))  # approach along the view
  action = jnp.stack([geometry.transform_to_action(geometry.make_transform(R, jnp.array([dx, 0.0, 0.02])))
                      for dx in (0.0, 0.02, -0.03)])
  for geom in (True, False):
    scene = dataclasses.replace(TINY, use_geometry=geom, pregrasp="scene")
    gd_s, params = build(scene)
    gd_g, params_g = build(dataclasses.replace(scene, pregrasp="gripper"))
    assert jax.tree.map(jnp.shape, params) == jax.tree.map(jnp.shape, params_g)
    drawn = jax.vmap(pregrasp.draw_gripper)(rgbd, view, proj, action)
    assert float(jnp.mean(jnp.any(drawn != rgbd, -1))) > 0.05  # the gripper fills part of each image
    got = apply(gd_g, params, "predict", rgbd, view, action, proj)
    extra = ()
    if geom:  # the shape network still sees the static scene, as in the paper
      identity = apply(gd_s, params, "shape.encode", rgbd[:, None], view[:, None])
      extra = (identity, apply(gd_s, params, "local_view", apply(gd_s, params, "shape.decoder", identity), action))
    np.testing.assert_allclose(got, apply(gd_s, params, "outcome", drawn, view, action, *extra), rtol=1e-4, atol=1e-5)
    assert not np.allclose(got, apply(gd_s, params, "predict", rgbd, view, action), atol=1e-5)
    with pytest.raises(ValueError, match="projection"):
      apply(gd_g, params, "predict", rgbd, view, action)
  # The config's hand is the one drawn: a 12 cm hand, approaching from above (its fingers seen
  # beside the palm, not hidden behind it), gives other images and so other logits.
  wide = GripperSpec(max_opening=0.12)
  gd_w, _ = build(dataclasses.replace(scene, pregrasp="gripper", gripper=wide.to_dict()))
  down = jnp.diag(jnp.array([1.0, -1.0, -1.0]))
  action = jnp.stack([geometry.transform_to_action(geometry.make_transform(down, jnp.array([dx, 0.0, 0.05])))
                      for dx in (0.0, 0.02, -0.03)])
  drawn = jax.vmap(pregrasp.draw_gripper)(rgbd, view, proj, action)
  drawn_w = jax.vmap(lambda *x: pregrasp.draw_gripper(*x, gripper=wide))(rgbd, view, proj, action)
  assert float(jnp.mean(jnp.any(drawn_w != drawn, -1))) > 0.002  # its wider fingers, a few pixels at 32 x 32
  got_w = apply(gd_w, params, "predict", rgbd, view, action, proj)
  np.testing.assert_allclose(got_w, apply(gd_s, params, "outcome", drawn_w, view, action), rtol=1e-4, atol=1e-5)
  assert not np.allclose(got_w, apply(gd_g, params, "predict", rgbd, view, action, proj), atol=1e-5)


def test_upconv_can_be_the_papers_stride2_deconvolution():
  """UpConv3D (3^3 conv + depth-to-space) reproduces a stride-2, 4^3 transposed convolution when
  its kernel is filled from the deconvolution's: each output phase takes a 2^3 input neighbourhood."""
  import jax
  import jax.numpy as jnp
  import numpy as np
  from flax import nnx
  from dggn_jax.models.networks import UpConv3D
  cin, cout = 3, 2
  x = jax.random.normal(jax.random.PRNGKey(0), (1, 4, 4, 4, cin))
  deconv = nnx.ConvTranspose(cin, cout, (4, 4, 4), strides=(2, 2, 2), padding="SAME", rngs=nnx.Rngs(1))
  ref = deconv(x)
  up = UpConv3D(cin, cout, rngs=nnx.Rngs(2))
  # The deconvolution is linear and shift-equivariant: read its kernel off its unit responses.
  n = 4 * 4 * 4 * cin
  basis = jnp.eye(n).reshape(n, 4, 4, 4, cin)
  resp = jax.vmap(lambda b: deconv(b[None]) - deconv.bias[...])(basis)
  w = np.zeros((3, 3, 3, cin, 8, cout))
  # output voxel (2i+a, 2j+b, 2k+c) of channel o: read the response of input (i+di, j+dj, k+dk)
  for a in range(2):
    for b in range(2):
      for c in range(2):
        for di in (-1, 0, 1):
          for dj in (-1, 0, 1):
            for dk in (-1, 0, 1):
              i, j, kk = 1 + di, 1 + dj, 1 + dk  # probe around input voxel (1, 1, 1)
              for ch in range(cin):
                idx = ((i * 4 + j) * 4 + kk) * cin + ch
                w[di + 1, dj + 1, dk + 1, ch, (a * 2 + b) * 2 + c] = resp[idx, 0, 2 + a, 2 + b, 2 + c]
  up.conv.kernel[...] = jnp.asarray(w.reshape(3, 3, 3, cin, 8 * cout))
  up.conv.bias[...] = jnp.tile(deconv.bias[...], 8)
  out = up(x)
  assert out.shape == ref.shape == (1, 8, 8, 8, cout)
  np.testing.assert_allclose(out, ref, atol=1e-5)
