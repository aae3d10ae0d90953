"""DGGN (paper Sec. III-E, Fig. 2) and the baseline CNN, in Flax NNX.

* ShapeNet: residual 2D CNN encoder of RGBD (H, W, 4) + the 4x4 view matrix -> 768-d identity
  units, averaged over the views of a scene; a 3D up-convolutional decoder -> 32^3 occupancy.
  The projector (``dggn_jax.projector``) renders that grid back to depth and silhouette.
* OutcomeNet: a 2D CNN state encoder of the pre-grasp RGBD + view matrix + 6-DOF action; with
  geometry it also sees the global identity units and a CNN code of the local 48x48 projection
  (depth + silhouette of the predicted grid with the gripper as camera); an MLP gives the logit.
* ``use_geometry=False`` (the baseline) drops the shape network and the local projection; the
  state encoder and predictor are the same modules with the same sizes.

Pre-grasp state: the paper's pre-grasp image shows the gripper at its pose. By default
(``ModelConfig.pregrasp="gripper"``) the open gripper is drawn into the static scene's RGBD at its
pose before the state encoder sees it (``dggn_jax.pregrasp``: exact and inside the jitted network,
so nothing is rendered or stored per grasp; it needs the view's projection matrix); with
``pregrasp="scene"`` the state encoder sees the static scene alone. Either way the action also
enters the state encoder as a conditioning vector, and the shape network sees the static scene.
``experiments/pregrasp.py`` measures the difference. The action vector is given in the world
frame or (``ModelConfig.action_frame="camera"``) in the view's camera frame;
``experiments/action_frame.py`` measures that.

The functional boundary: ``graphdef, params = build(cfg, seed)`` once; then ``apply`` merges
inside jitted functions, so training, CEM and checkpoints see plain pytrees.
"""

from __future__ import annotations

import json
import math

import jax
import jax.numpy as jnp
from flax import nnx

from dggn_jax import geometry, pregrasp, projector
from dggn_jax.models.config import ModelConfig
from dggn_jax.models.layers import ImageEncoder, ResBlock, _groups

RGB_SCALE = 255.0


def preprocess_rgbd(rgb: jax.Array, depth: jax.Array, near: float, far: float) -> jax.Array:
  """Network input (..., H, W, 4) in about [-0.5, 0.5] from uint8 rgb (..., H, W, 3), depth (..., H, W)."""
  rgb = jnp.asarray(rgb, jnp.float32) / RGB_SCALE - 0.5
  d = (jnp.asarray(depth, jnp.float32) - near) / (far - near) - 0.5
  return jnp.concatenate([rgb, d[..., None]], axis=-1)


def action_features(action: jax.Array, view: jax.Array | None = None) -> jax.Array:
  """(B, 12) position + flattened rotation matrix of 6-DOF actions (B, 6); no Euler wrap-around.

  With ``view`` (B, 4, 4) (world -> camera) the pose is taken in that camera's frame.
  """
  T = jax.vmap(geometry.action_to_transform)(action)
  if view is not None:
    T = view @ T
  return jnp.concatenate([T[:, :3, 3], T[:, :3, :3].reshape(-1, 9)], axis=-1)


def _dtype(cfg: ModelConfig):
  return jnp.bfloat16 if cfg.dtype == "bfloat16" else jnp.float32


class UpConv3D(nnx.Module):
  """A stride-2 3D up-convolution as a sub-pixel convolution: a 3^3 convolution to 8 x ``cout``
  channels, then each voxel's channels spread over its 2 x 2 x 2 children (3D depth-to-space).

  Every output phase of the paper's stride-2, 4^3-kernel deconvolution depends on a 2^3
  neighbourhood of input voxels, which a 3^3 kernel covers, so this layer can represent that
  deconvolution exactly (and more). It is used because XLA's CPU backend runs transposed 3D
  convolutions about 60x slower than this (measured, batch 8, 16^3 x 16 -> 32^3 x 8: 1,886 ms vs
  33 ms on 2 cores), which made shape training on a laptop impractical; on GPU both are fast.
  """

  def __init__(self, cin: int, cout: int, *, rngs: nnx.Rngs, dtype=None):
    self.cout = cout
    self.conv = nnx.Conv(cin, 8 * cout, (3, 3, 3), rngs=rngs, dtype=dtype)

  def __call__(self, x: jax.Array) -> jax.Array:
    h = self.conv(x)
    b, d, hh, w, _ = h.shape
    h = h.reshape(b, d, hh, w, 2, 2, 2, self.cout).transpose(0, 1, 4, 2, 5, 3, 6, 7)
    return h.reshape(b, 2 * d, 2 * hh, 2 * w, self.cout)


class VoxelDecoder(nnx.Module):
  """identity (B, D) -> occupancy (B, R, R, R) in [0, 1] by stride-2 3D up-convolutions."""

  def __init__(self, cfg: ModelConfig, *, rngs: nnx.Rngs):
    dt = _dtype(cfg)
    b, w0 = cfg.decoder_base, cfg.decoder_widths[0]
    self.base, self.w0 = b, w0
    self.fc = nnx.Linear(cfg.identity_dim, b ** 3 * w0, rngs=rngs, dtype=dt)
    ups, cin = [], w0
    for w in cfg.decoder_widths[1:]:
      ups.append(UpConv3D(cin, w, rngs=rngs, dtype=dt))
      ups.append(ResBlock(w, w, 1, 3, rngs=rngs, dtype=dt))
      cin = w
    self.ups = nnx.List(ups)
    self.norm = nnx.GroupNorm(cin, num_groups=_groups(cin), rngs=rngs, dtype=dt)
    # The last up-convolution writes the occupancy logits at full resolution, as the paper's last
    # deconvolution does: no 3^3 convolution runs on the 32^3 grid itself (on CPU each would cost
    # 0.1-0.25 s per batch of 8; measured).
    self.out = UpConv3D(cin, 1, rngs=rngs, dtype=dt)

  def __call__(self, identity: jax.Array) -> jax.Array:
    h = nnx.relu(self.fc(identity)).reshape(-1, self.base, self.base, self.base, self.w0)
    for layer in self.ups:
      h = layer(h)
    logits = self.out(nnx.relu(self.norm(h)))[..., 0]
    return jax.nn.sigmoid(logits.astype(jnp.float32))


class ShapeNet(nnx.Module):
  """Multi-view RGBD + view matrices -> identity units (mean over views) -> occupancy grid."""

  def __init__(self, cfg: ModelConfig, *, rngs: nnx.Rngs):
    self.encoder = ImageEncoder(4, cfg.image_size, cfg.shape_widths, 16, cfg.identity_dim, rngs=rngs,
                                dtype=_dtype(cfg))
    self.decoder = VoxelDecoder(cfg, rngs=rngs)

  def encode(self, rgbd: jax.Array, view: jax.Array) -> jax.Array:
    """rgbd (B, V, H, W, 4), view (B, V, 4, 4) -> identity (B, D), the mean over the V views."""
    B, V = rgbd.shape[:2]
    z = self.encoder(rgbd.reshape((B * V,) + rgbd.shape[2:]), view.reshape(B * V, 16))
    return z.astype(jnp.float32).reshape(B, V, -1).mean(axis=1)

  def __call__(self, rgbd: jax.Array, view: jax.Array) -> jax.Array:
    return self.decoder(self.encode(rgbd, view))


class OutcomeNet(nnx.Module):
  """State encoder (+ local view encoder with geometry) and the fully connected outcome predictor."""

  def __init__(self, cfg: ModelConfig, *, rngs: nnx.Rngs):
    dt = _dtype(cfg)
    self.use_geometry = cfg.use_geometry
    self.action_frame = cfg.action_frame
    self.pregrasp = cfg.pregrasp
    self.hand = cfg.hand  # the gripper drawn into the pre-grasp image
    self.state = ImageEncoder(4, cfg.image_size, cfg.state_widths, 16 + 12, cfg.state_dim, rngs=rngs,
                              dtype=dt)
    width = cfg.state_dim
    if cfg.use_geometry:
      spec = cfg.gripper_spec
      self.local = ImageEncoder(2, spec.height, cfg.local_widths, 0, cfg.local_dim, rngs=rngs, dtype=dt)
      width += cfg.identity_dim + cfg.local_dim
    self.fc1 = nnx.Linear(width, cfg.hidden_dim, rngs=rngs)
    self.fc2 = nnx.Linear(cfg.hidden_dim, cfg.hidden_dim, rngs=rngs)
    self.fc3 = nnx.Linear(cfg.hidden_dim, 1, rngs=rngs)

  def __call__(self, rgbd, view, action, identity=None, local=None, projection=None) -> jax.Array:
    """rgbd (B, H, W, 4), view (B, 4, 4), action (B, 6) [, identity (B, D), local (B, 48, 48, 2)]
    [, projection (B, 4, 4), needed with ``pregrasp="gripper"``] -> logits (B,)."""
    if self.pregrasp == "gripper":
      if projection is None:
        raise ValueError('pregrasp="gripper" draws the gripper into the image: pass the views\' projection matrices')
      draw = lambda *x: pregrasp.draw_gripper(*x, gripper=self.hand)
      rgbd = jax.vmap(draw)(rgbd, view, projection, action)
    feats = action_features(action, view if self.action_frame == "camera" else None)
    cond = jnp.concatenate([view.reshape(-1, 16), feats], axis=-1)
    parts = [self.state(rgbd, cond).astype(jnp.float32)]
    if self.use_geometry:
      if identity is None or local is None:
        raise ValueError("the geometry-aware outcome network needs identity units and the local view")
      parts += [identity, self.local(local).astype(jnp.float32)]
    h = nnx.relu(self.fc1(jnp.concatenate(parts, axis=-1)))
    h = nnx.relu(self.fc2(h))
    return self.fc3(h)[:, 0]


class DGGN(nnx.Module):
  """The whole model: ``shape`` (absent in the baseline) and ``outcome``."""

  def __init__(self, cfg: ModelConfig, *, rngs: nnx.Rngs):
    self.cfg = cfg
    self.shape = ShapeNet(cfg, rngs=rngs) if cfg.use_geometry else None
    self.outcome = OutcomeNet(cfg, rngs=rngs)

  def local_view(self, occupancy: jax.Array, action: jax.Array) -> jax.Array:
    """(B, 48, 48, 2) normalised local depth + silhouette of grids (B, R, R, R) at actions (B, 6)."""
    cfg, spec = self.cfg, self.cfg.gripper_spec
    grid = cfg.voxel_grid

    def one(occ, a):
      return projector.project(occ, spec.camera(geometry.action_to_transform(a)), grid,
                               num_samples=cfg.num_samples, depth_mode="hard", impl=cfg.projector_impl)

    out = jax.vmap(one)(occupancy, action)
    d = (out.depth - spec.near) / (spec.far - spec.near) - 0.5
    return jnp.stack([d, out.mask], axis=-1)

  def predict(self, rgbd, view, action, projection=None, *, freeze_shape: bool = True,
              occupancy=None) -> jax.Array:
    """Success logits (B,) of actions (B, 6) in scenes seen as rgbd (B, H, W, 4) with view (B, 4, 4)
    [and projection (B, 4, 4), which ``pregrasp="gripper"`` needs]. ``occupancy`` (B, R, R, R):
    a grid to take the local view from instead of the predicted one (the oracle's true voxels)."""
    if self.shape is None:
      return self.outcome(rgbd, view, action, projection=projection)
    identity = self.shape.encode(rgbd[:, None], view[:, None])
    if occupancy is None:
      occupancy = self.shape.decoder(identity)
    if freeze_shape:  # stage 2 of the paper: the shape network is fixed
      identity, occupancy = jax.lax.stop_gradient(identity), jax.lax.stop_gradient(occupancy)
    return self.outcome(rgbd, view, action, identity, self.local_view(occupancy, action), projection)

  def predict_grouped(self, rgbd, view, actions, projection=None, occupancy=None) -> jax.Array:
    """Logits (M, K) of K candidate actions (M, K, 6) per scene view rgbd (M, H, W, 4), view (M, 4, 4)
    [, projection (M, 4, 4)] [, occupancy (M, R, R, R): as for ``predict``].

    The same numbers as ``predict`` on the rows repeated K times, but the shape network runs once
    per view rather than once per candidate (what a planner scoring many poses needs).
    """
    m, k = actions.shape[:2]
    rep = lambda x: jnp.repeat(x, k, axis=0)
    flat = actions.reshape(m * k, 6)
    proj = None if projection is None else rep(projection)
    if self.shape is None:
      return self.outcome(rep(rgbd), rep(view), flat, projection=proj).reshape(m, k)
    identity = self.shape.encode(rgbd[:, None], view[:, None])
    if occupancy is None:
      occupancy = self.shape.decoder(identity)
    logits = self.outcome(rep(rgbd), rep(view), flat, rep(identity), self.local_view(rep(occupancy), flat), proj)
    return logits.reshape(m, k)


def build(cfg: ModelConfig, seed: int = 0, abstract: bool = False):
  """(graphdef, params) of a freshly initialised DGGN (or baseline) for ``cfg``.

  ``abstract``: the params as shapes and dtypes only (``jax.ShapeDtypeStruct``), for a caller that
  needs the graphdef or a checkpoint's restore target. It skips the initialisers, whose ~100
  small programs cost 15-25 s of compilation on a CPU in every new process. The abstract pair is
  made once per (config, seed) and shared by every later call: read it, do not change it.
  """
  make = lambda: DGGN(cfg, rngs=nnx.Rngs(seed))
  if not abstract:
    return nnx.split(make())
  key = (json.dumps(cfg.to_dict(), sort_keys=True, default=str), int(seed))
  if key not in _ABSTRACT:  # tracing the constructor takes seconds; evaluation, planning, the
    _ABSTRACT[key] = nnx.split(nnx.eval_shape(make))  # report and every restore ask again
  return _ABSTRACT[key]


_ABSTRACT: dict[tuple, tuple] = {}  # build(..., abstract=True) per (config, seed): shapes only, immutable


def parameter_count(params) -> int:
  """Number of scalars in a params pytree (arrays or ``jax.ShapeDtypeStruct`` leaves alike)."""
  return int(sum(math.prod(leaf.shape) for leaf in jax.tree.leaves(params)))


def apply(graphdef, params, method: str, *args, **kwargs):
  """Call ``method`` of the model made of (graphdef, params): pure, jit- and grad-friendly."""
  model = nnx.merge(graphdef, params)
  target = model
  for part in method.split("."):
    target = getattr(target, part)
  return target(*args, **kwargs)
