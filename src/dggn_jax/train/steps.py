"""Losses and pure, jitted train steps. The data live on the device; each step samples its batch.

Holding every render and grasp on the accelerator (a few GB at paper scale) and sampling the batch
inside the step removes the input pipeline: no host round trip per step, nothing to prefetch.
With several devices the sampled batch is sharded along the mesh's ``data`` axis and the
parameters are replicated, so the same code runs on one CPU and on many GPUs.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import optax
from flax import struct
from jax.sharding import Mesh, NamedSharding, PartitionSpec as P

from dggn_jax import geometry, projector
from dggn_jax.models import ModelConfig, preprocess_rgbd
from dggn_jax.models.networks import apply
from dggn_jax.train.config import TrainConfig


@struct.dataclass
class SceneViews:
  """All rendered views of S scenes (V views each, H x W), as device arrays."""
  rgb: jax.Array  # (S, V, H, W, 3) uint8
  depth: jax.Array  # (S, V, H, W) float32 metres, Z_far where empty
  mask: jax.Array  # (S, V, H, W) uint8 silhouette of the object
  view: jax.Array  # (S, V, 4, 4) T_cam_world
  projection: jax.Array  # (S, V, 4, 4)
  near: float = struct.field(pytree_node=False)
  far: float = struct.field(pytree_node=False)


@struct.dataclass
class Grasps:
  """Labelled grasps: the scene each belongs to, its 6-DOF action and its outcome."""
  scene: jax.Array  # (G,) int32 index into SceneViews
  action: jax.Array  # (G, 6) float32
  label: jax.Array  # (G,) float32 in {0, 1}


@struct.dataclass
class TrainState:
  step: jax.Array  # () int32
  params: dict
  opt_state: optax.OptState


def make_optimizer(cfg: TrainConfig, params=None, trainable: str | None = None):
  """Adam with global-norm clipping; ``trainable`` = top-level key of the only params to update."""
  opt = optax.adam if cfg.optimizer == "adam" else optax.sgd
  tx = optax.chain(optax.clip_by_global_norm(cfg.grad_clip), opt(cfg.learning_rate))
  if trainable is None:
    return tx
  def labels(tree):
    def label(path, _):
      top = getattr(path[0], "key", getattr(path[0], "name", None))
      return "train" if top == trainable else "freeze"
    return jax.tree_util.tree_map_with_path(label, tree)

  return optax.multi_transform({"train": tx, "freeze": optax.set_to_zero()}, labels)


def init_state(params, tx) -> TrainState:
  return TrainState(step=jnp.zeros((), jnp.int32), params=params, opt_state=tx.init(params))


def abstract_state(params, tx, sharding=None) -> TrainState:
  """``init_state``'s shapes and dtypes (placed by ``sharding``): a checkpoint's restore target."""
  return jax.tree.map(lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype, sharding=sharding),
                      jax.eval_shape(lambda p: init_state(p, tx), params))


def _pick_views(key, n_rows: int, allowed: jax.Array, k: int) -> jax.Array:
  """(n_rows, k) distinct view indices per row, drawn from ``allowed`` (Va,)."""
  scores = jax.random.uniform(key, (n_rows, allowed.shape[0]))
  return allowed[jnp.argsort(scores, axis=1)[:, :k]]


def sample_shape_batch(key, data: SceneViews, scenes: jax.Array, views: jax.Array, batch: int, k: int):
  """A shape batch: ``batch`` scenes from ``scenes``, ``k`` distinct views each from ``views``."""
  ks, kv = jax.random.split(key)
  s = scenes[jax.random.randint(ks, (batch,), 0, scenes.shape[0])]
  v = _pick_views(kv, batch, views, k)
  take = lambda a: a[s[:, None], v]
  return {"rgbd": preprocess_rgbd(take(data.rgb), take(data.depth), data.near, data.far),
          "depth": take(data.depth), "mask": take(data.mask).astype(jnp.float32),
          "view": take(data.view), "projection": take(data.projection)}


def sample_outcome_batch(key, data: SceneViews, grasps: Grasps, views: jax.Array, batch: int,
                         balanced: bool = False, voxels: jax.Array | None = None):
  """An outcome batch: ``batch`` grasps, each seen from one random allowed view of its scene
  (with ``voxels`` (S, R, R, R), also each grasp's scene's true grid, under "voxels").

  ``balanced``: successes and failures are drawn with equal probability (each class uniformly
  within itself; a class that is absent leaves the other uniform), so the classifier is trained
  for the balanced evaluation sets rather than for the labels' natural success rate.
  """
  kg, kv = jax.random.split(key)
  n = grasps.label.shape[0]
  if balanced:
    pos = grasps.label > 0.5
    n_pos = jnp.sum(pos)
    w = jnp.where(pos, 0.5 / jnp.maximum(n_pos, 1), 0.5 / jnp.maximum(n - n_pos, 1))
    w = jnp.where((n_pos == 0) | (n_pos == n), 1.0 / n, w)
    g = jax.random.choice(kg, n, (batch,), p=w / jnp.sum(w))
  else:
    g = jax.random.randint(kg, (batch,), 0, n)
  s = grasps.scene[g]
  v = views[jax.random.randint(kv, (batch,), 0, views.shape[0])]
  out = {"rgbd": preprocess_rgbd(data.rgb[s, v], data.depth[s, v], data.near, data.far),
         "view": data.view[s, v], "projection": data.projection[s, v], "action": grasps.action[g],
         "label": grasps.label[g]}
  if voxels is not None:
    out["voxels"] = voxels[s].astype(jnp.float32)
  return out


def shape_loss(graphdef, params, batch, model_cfg: ModelConfig, cfg: TrainConfig):
  """Paper Eq. 2: lambda_D * L1(foreground depth) + lambda_M * L2(silhouette) over the k views."""
  occ = apply(graphdef, params, "shape", batch["rgbd"], batch["view"])  # (B, R, R, R)
  H, W = batch["depth"].shape[-2:]
  grid = model_cfg.voxel_grid

  def one(o, view, proj):
    cam = geometry.Camera(view=view, projection=proj, height=H, width=W)
    return projector.project(o, cam, grid, num_samples=model_cfg.num_samples,
                             depth_mode=model_cfg.depth_mode, impl=model_cfg.projector_impl)

  out = jax.vmap(jax.vmap(one, in_axes=(None, 0, 0)))(occ, batch["view"], batch["projection"])
  fg = batch["mask"]
  l_depth = jnp.sum(jnp.abs(out.depth - batch["depth"]) * fg) / jnp.maximum(jnp.sum(fg), 1.0)
  l_mask = jnp.mean((out.mask - fg) ** 2)
  loss = cfg.lambda_depth * l_depth + cfg.lambda_mask * l_mask
  iou = jnp.sum((out.mask > 0.5) & (fg > 0.5)) / jnp.maximum(jnp.sum((out.mask > 0.5) | (fg > 0.5)), 1)
  return loss, {"depth_l1": l_depth, "mask_l2": l_mask, "mask_iou": iou}


def outcome_loss(graphdef, params, batch, model_cfg: ModelConfig, cfg: TrainConfig):
  """Binary cross-entropy of the success logit; also accuracy."""
  extra = {"occupancy": batch["voxels"]} if cfg.true_geometry else {}
  logits = apply(graphdef, params, "predict", batch["rgbd"], batch["view"], batch["action"],
                 batch.get("projection"), freeze_shape=cfg.freeze_shape, **extra)
  loss = jnp.mean(optax.sigmoid_binary_cross_entropy(logits, batch["label"]))
  acc = jnp.mean((logits > 0) == (batch["label"] > 0.5))
  return loss, {"accuracy": acc}


def data_mesh(devices=None) -> Mesh:
  """A 1-D mesh named ``data`` over all (or the given) devices."""
  devices = jax.devices() if devices is None else list(devices)
  return Mesh(np.array(devices), ("data",))


def make_train_step(graphdef, model_cfg: ModelConfig, cfg: TrainConfig, tx, sample_fn, mesh: Mesh):
  """A jitted ``step(state, key, data) -> (state, metrics)`` with the state donated.

  ``sample_fn(key, data) -> batch`` draws the batch on device; it is sharded along ``data``.
  Logged: loss and its parts, grad, param and update global norms.
  """
  loss_fn = shape_loss if cfg.stage == "shape" else outcome_loss
  batch_sharding = NamedSharding(mesh, P("data"))
  replicated = NamedSharding(mesh, P())

  def step(state: TrainState, key, data):
    key = jax.random.fold_in(key, state.step)
    batch = sample_fn(key, data)
    batch = jax.tree.map(lambda x: jax.lax.with_sharding_constraint(x, batch_sharding), batch)
    (loss, aux), grads = jax.value_and_grad(
        lambda p: loss_fn(graphdef, p, batch, model_cfg, cfg), has_aux=True)(state.params)
    updates, opt_state = tx.update(grads, state.opt_state, state.params)
    params = optax.apply_updates(state.params, updates)
    metrics = dict(aux, loss=loss, grad_norm=optax.tree.norm(grads),
                   param_norm=optax.tree.norm(params), update_norm=optax.tree.norm(updates))
    new = TrainState(step=state.step + 1, params=params, opt_state=opt_state)
    return new, metrics

  return jax.jit(step, donate_argnums=(0,), out_shardings=(replicated, replicated))


def make_eval_fn(graphdef, model_cfg: ModelConfig, cfg: TrainConfig):
  """Jitted ``evaluate(params, batch) -> metrics`` (the same loss, no update)."""
  loss_fn = shape_loss if cfg.stage == "shape" else outcome_loss

  @jax.jit
  def evaluate(params, batch):
    loss, aux = loss_fn(graphdef, params, batch, model_cfg, cfg)
    return dict(aux, loss=loss)

  return evaluate

