"""Evaluation in the layout of the paper's Tables I and II, and shape quality (IoU).

* Outcome accuracy: every grasp of the (balanced, 50 % success) evaluation set is classified from
  each view of its scene at a given elevation (8 azimuths); accuracy is averaged per object
  category and over all grasps, for each elevation (15 and 45 deg seen in training, 30 and 60
  deg novel). Random guessing scores 50 % on balanced sets.
* Shape: IoU of the predicted 32^3 grid (thresholded at 0.5) from a single view against the
  ground-truth voxels, and the depth / silhouette error of its projection in that view.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np

from dggn_jax import geometry, projector
from dggn_jax.stats import roc_auc
from dggn_jax.models import ModelConfig, preprocess_rgbd
from dggn_jax.models.networks import apply
from dggn_jax.objects.asset import category_order
from dggn_jax.train.steps import Grasps, SceneViews


def _batches(n: int, size: int):
  for i in range(0, n, size):
    yield np.arange(i, min(i + size, n))


_JITTED: dict[tuple, tuple] = {}  # (kind, id(graphdef), ...) -> (graphdef, jitted fn); graphdefs hold dicts


def _cached_jit(kind: str, graphdef, make, *key):
  """One jitted function per (kind, model, key), shared by every call (no re-tracing per view)."""
  k = (kind, id(graphdef)) + key
  hit = _JITTED.get(k)
  if hit is None or hit[0] is not graphdef:
    hit = _JITTED[k] = (graphdef, jax.jit(make()))
  return hit[1]


def _predict_fn(graphdef):
  return _cached_jit("predict", graphdef, lambda: lambda p, rgbd, view, action, proj: apply(
      graphdef, p, "predict", rgbd, view, action, proj))


def grouped_logits_fn(graphdef, with_occupancy: bool = False):
  """The jitted ``DGGN.predict_grouped`` of a model: (params, rgbd (M, H, W, 4), view (M, 4, 4),
  actions (M, K, 6), projection (M, 4, 4)[, occupancy (M, R, R, R)]) -> logits (M, K); one per
  model, shared by evaluation and planning. ``with_occupancy``: the variant that takes the grid
  (the oracle's true voxels) instead of predicting it."""
  def make():
    if with_occupancy:
      def grouped_scores_given_grid(p, rgbd, view, actions, proj, occ):
        return apply(graphdef, p, "predict_grouped", rgbd, view, actions, proj, occupancy=occ)
      return grouped_scores_given_grid

    def grouped_scores(p, rgbd, view, actions, proj):  # the name JAX's compile events carry
      return apply(graphdef, p, "predict_grouped", rgbd, view, actions, proj)
    return grouped_scores

  return _cached_jit("grouped", graphdef, make, with_occupancy)


def grouped_logits(graphdef, params, observe, actions: np.ndarray, batch: int = 256) -> np.ndarray:
  """Logits (M, K) of K actions for each of M observations, ``batch`` actions per network call.

  observe(rows (m,)) -> (rgbd (m, H, W, 4), view (m, 4, 4), projection (m, 4, 4)[, occupancy
  (m, R, R, R)]) of those rows; actions: (M, K, 6). Calls of max(1, batch // K) observations, the
  last one padded (one compiled shape), bound the memory: one call on all of a planning step's
  candidates (868 searches x 64 CEM candidates, each with its own pre-grasp image) asked XLA for
  tens of GB.
  """
  m_total, k = actions.shape[:2]
  m = call_rows(m_total, k, batch)
  out = np.zeros((m_total, k), np.float32)
  for idx in _batches(m_total, m):
    rows = np.concatenate([idx, np.repeat(idx[:1], m - len(idx))])
    obs = observe(rows)
    rgbd, view, proj, extra = obs[0], obs[1], obs[2], tuple(obs[3:])
    fn = grouped_logits_fn(graphdef, with_occupancy=bool(extra))
    out[idx] = np.asarray(fn(params, rgbd, view, jnp.asarray(actions[rows]), proj, *extra))[:len(idx)]
  return out


def call_rows(m_total: int, k: int, batch: int) -> int:
  """Observations per network call of ``grouped_logits`` on M x K actions: the compiled shape."""
  return max(1, min(m_total, batch // k))


def precompile_grouped(graphdef, params, m: int, k: int, height: int, width: int) -> None:
  """Compile the program ``grouped_logits`` calls for m observations x k actions of height x width
  views, without running it: with JAX's persistent compilation cache on, a later call loads it.

  params: the parameters or their ``jax.ShapeDtypeStruct``s, which must carry the sharding the
  real ones will have (it is part of the program).
  """
  f32 = lambda *shape: jax.ShapeDtypeStruct(shape, jnp.float32)
  grouped_logits_fn(graphdef).lower(params, f32(m, height, width, 4), f32(m, 4, 4), f32(m, k, 6),
                                    f32(m, 4, 4)).compile()


def category_percent(values: np.ndarray, categories: np.ndarray) -> dict:
  """{category: 100 * mean of values over its rows, ..., "all": 100 * mean} (categories present)."""
  values, categories = np.asarray(values, np.float64), np.asarray(categories)
  row = {c: float(100 * values[categories == c].mean()) for c in category_order(categories.tolist())}
  row["all"] = float(100 * values.mean())
  return row


def se_points(n: int, p: float = 0.5) -> float:
  """Binomial standard error, in percentage points, of an accuracy near ``p`` over ``n`` grasps."""
  return round(100 * math.sqrt(p * (1 - p) / max(n, 1)), 2)


def _pad_to(n: int, batch: int) -> int:
  """The compiled batch: ``batch``, or n rounded up to a multiple of 8 when fewer (no wasted work)."""
  return min(batch, -(-n // 8) * 8)


def outcome_logits(graphdef, params, views: SceneViews, grasps: Grasps, view_index: np.ndarray,
                   batch: int = 256) -> np.ndarray:
  """Logits (G,) of every grasp seen from view ``view_index[g]`` of its scene (one row per grasp)."""
  predict = _predict_fn(graphdef)
  scene = np.asarray(grasps.scene)
  size = _pad_to(len(scene), batch)
  out = []
  for idx in _batches(len(scene), size):
    s, v = scene[idx], np.asarray(view_index)[idx]
    pad = size - len(idx)  # one compiled shape for every batch
    s, v, a = (np.concatenate([x, np.repeat(x[:1], pad, 0)]) for x in (s, v, np.asarray(grasps.action)[idx]))
    rgbd = preprocess_rgbd(views.rgb[s, v], views.depth[s, v], views.near, views.far)
    out.append(np.asarray(predict(params, rgbd, views.view[s, v], jnp.asarray(a), views.projection[s, v]))[:len(idx)])
  return np.concatenate(out) if out else np.zeros(0, np.float32)


def view_logits(graphdef, params, views: SceneViews, grasps: Grasps, view: int,
                batch: int = 256, occupancy: np.ndarray | None = None) -> np.ndarray:
  """Logits (G,) of every grasp seen from view ``view`` of its scene; the same numbers as
  ``outcome_logits`` with a constant view, but the shape network runs once per scene rather than
  once per grasp (``DGGN.predict_grouped``): scenes x their grasps, ``batch`` grasps per call.
  ``occupancy`` (S, R, R, R): each scene's grid to use instead of the predicted one (the oracle)."""
  scene = np.asarray(grasps.scene)
  n = len(scene)
  if n == 0:
    return np.zeros(0, np.float32)
  used, inverse, counts = np.unique(scene, return_inverse=True, return_counts=True)
  k = int(counts.max())
  order = np.argsort(inverse, kind="stable")
  slot = np.empty(n, np.int64)
  slot[order] = np.arange(n) - np.repeat(np.cumsum(counts) - counts, counts)
  actions = np.zeros((len(used), k, 6), np.float32)
  actions[inverse, slot] = np.asarray(grasps.action, np.float32)

  def observe(rows):
    s = used[rows]
    rgbd = preprocess_rgbd(views.rgb[s, view], views.depth[s, view], views.near, views.far)
    if occupancy is None:
      return rgbd, views.view[s, view], views.projection[s, view]
    return rgbd, views.view[s, view], views.projection[s, view], jnp.asarray(occupancy[s], jnp.float32)

  out = grouped_logits(graphdef, params, observe, actions, batch)
  return out[inverse, slot]


def outcome_table(graphdef, params, views: SceneViews, grasps: Grasps, scene_categories,
                  view_angles: np.ndarray, elevations=(15.0, 30.0, 45.0, 60.0), batch: int = 256,
                  azimuths: int | None = None, occupancy: np.ndarray | None = None,
                  auc: dict | None = None) -> dict:
  """{elevation: {category: accuracy %, ..., "all": %}} over all azimuths at each elevation.

  scene_categories: (S,) category of each scene; view_angles: (V, 2) azimuth, elevation degrees.
  azimuths: classify from this many of each elevation's views, spread evenly (default all).
  occupancy: (S, R, R, R) grids to use instead of the predicted ones (the oracle's true voxels).
  auc: if given, receives {elevation: ROC AUC over every (grasp, view) pair of that elevation}.
  """
  cats = np.asarray(scene_categories)[np.asarray(grasps.scene)]
  labels = np.asarray(grasps.label) > 0.5
  table = {}
  for el in elevations:
    view_ids = np.nonzero(np.isclose(view_angles[:, 1], el))[0]
    if len(view_ids) == 0:
      raise ValueError(f"no views at elevation {el} (have {sorted(set(view_angles[:, 1]))})")
    if azimuths is not None:
      if azimuths < 1:
        raise ValueError(f"azimuths must be >= 1, got {azimuths}")
      view_ids = view_ids[np.linspace(0, len(view_ids), min(azimuths, len(view_ids)), endpoint=False).astype(int)]
    correct = np.zeros(len(labels))
    scores = []
    for v in view_ids:
      logits = view_logits(graphdef, params, views, grasps, int(v), batch, occupancy)
      correct += (logits > 0) == labels
      scores.append(logits)
    table[float(el)] = category_percent(correct / len(view_ids), cats)
    if auc is not None:
      auc[float(el)] = roc_auc(np.concatenate(scores), np.tile(labels, len(view_ids)))
  return table


def _shape_metrics(graphdef, model_cfg: ModelConfig, near: float, far: float):
  """(params, rgb, depth, view, proj, gt) -> per-scene voxel IoU and foreground depth L1."""
  grid = model_cfg.voxel_grid

  def run(p, rgb, depth, view, proj, gt):
    H, W = depth.shape[-2:]
    rgbd = preprocess_rgbd(rgb, depth, near, far)[:, None]
    occ = apply(graphdef, p, "shape", rgbd, view[:, None])
    pred, true = occ > 0.5, gt > 0.5
    iou = jnp.sum(pred & true, (1, 2, 3)) / jnp.maximum(jnp.sum(pred | true, (1, 2, 3)), 1)

    def one(o, v, pr):
      return projector.project(o, geometry.Camera(view=v, projection=pr, height=H, width=W), grid,
                               num_samples=model_cfg.num_samples, depth_mode="hard")

    out = jax.vmap(one)(occ, view, proj)
    fg = (out.mask > 0.5) & (depth < far - 1e-4)
    l1 = jnp.sum(jnp.abs(out.depth - depth) * fg, (1, 2)) / jnp.maximum(jnp.sum(fg, (1, 2)), 1)
    return iou, l1

  return run


def _shape_fn(graphdef, model_cfg: ModelConfig, near: float, far: float):
  return _cached_jit("shape", graphdef, lambda: _shape_metrics(graphdef, model_cfg, near, far),
                     repr(model_cfg), float(near), float(far))


def precompile_shape_quality(graphdef, params, model_cfg: ModelConfig, views: SceneViews, voxels,
                             batch: int = 16) -> None:
  """Compile the program ``shape_quality`` calls on ``views`` and ``voxels`` (arrays, or anything
  with their shape and dtype) at ``batch``, without running it: with JAX's persistent compilation
  cache on, a later call loads it. params: as for ``precompile_grouped``."""
  S, _, H, W = views.depth.shape
  b = _pad_to(S, batch)
  like = lambda x, *shape: jax.ShapeDtypeStruct(shape, jax.dtypes.canonicalize_dtype(x.dtype))
  _shape_fn(graphdef, model_cfg, views.near, views.far).lower(
      params, like(views.rgb, b, H, W, 3), like(views.depth, b, H, W), like(views.view, b, 4, 4),
      like(views.projection, b, 4, 4), like(voxels, b, *voxels.shape[1:])).compile()


def shape_quality(graphdef, params, model_cfg: ModelConfig, views: SceneViews, voxels: np.ndarray,
                  view_ids, batch: int = 16, categories=None) -> dict:
  """Single-view shape quality: voxel IoU vs ground truth, and the projection's depth/mask error.

  voxels: (S, R, R, R) ground truth; view_ids: the views to reconstruct from (each scene, each view).
  Returns the mean voxel IoU and mean foreground depth L1 (m) over scenes x views, and with
  ``categories`` (S,) the mean IoU of each category's scenes under "by_category".
  """
  run = _shape_fn(graphdef, model_cfg, views.near, views.far)
  ious, l1s = [], []
  S = views.rgb.shape[0]
  batch = _pad_to(S, batch)
  for v in view_ids:
    for idx in _batches(S, batch):
      pad = batch - len(idx)
      s = np.concatenate([idx, np.repeat(idx[:1], pad)])
      iou, l1 = run(params, views.rgb[s, v], views.depth[s, v], views.view[s, v], views.projection[s, v],
                    jnp.asarray(voxels)[s])
      ious.append(np.asarray(iou)[:len(idx)])
      l1s.append(np.asarray(l1)[:len(idx)])
  iou = np.concatenate(ious)
  out = {"voxel_iou": float(np.mean(iou)), "depth_l1_m": float(np.mean(np.concatenate(l1s))),
         "views": [int(v) for v in view_ids]}
  if categories is not None:
    per_scene = np.tile(np.asarray(categories), len(view_ids))  # rows: view-major, scenes in order
    out["by_category"] = {"voxel_iou": {c: float(iou[per_scene == c].mean())
                                        for c in category_order(set(per_scene.tolist()))}}
  return out


def markdown_table(rows: dict[str, dict], title: str, floor: float | None = 50.0) -> str:
  """A markdown table like the paper's: one row per method, a column per category and "all"."""
  cols = category_order(k for r in rows.values() for k in r) + ["all"]
  lines = [f"**{title}**", "", "| method | " + " | ".join(cols) + " |",
           "| --- |" + " --- |" * len(cols)]
  best = {c: max(r.get(c, -1) for r in rows.values()) for c in cols}
  for name, r in rows.items():
    cells = [(f"**{r[c]:.2f}**" if r[c] == best[c] and len(rows) > 1 else f"{r[c]:.2f}") if c in r else "–"
             for c in cols]
    lines.append(f"| {name} | " + " | ".join(cells) + " |")
  if floor is not None:
    lines.append("| random guess | " + " | ".join(f"{floor:.2f}" for _ in cols) + " |")
  return "\n".join(lines) + "\n"
