"""The report's figures: the test scenes' inputs and reconstructions, DGGN's local gripper views,
planning trajectories (PIL image grids), and the accuracy, paired-difference, planning and
training charts (``dggn_jax.charts``). Each function reads the workdir through the pipeline and
writes one PNG.
"""

from __future__ import annotations

import functools
import json
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from dggn_jax import charts, geometry, layout, pregrasp, projector, viz
from dggn_jax.diagnostics import NAMES
from dggn_jax.models import build, preprocess_rgbd
from dggn_jax.models.networks import apply
from dggn_jax.objects.asset import CATEGORIES, category_order

# The paper's figures, for the reader's side-by-side (Tables I-III, "all" column).
PAPER = {"outcome": {"baseline": {15: 71.42, 45: 71.32, 30: 69.50, 60: 70.18},
                     "dggn": {15: 76.55, 45: 77.25, 30: 75.27, 60: 75.76}},
         "planning": {"baseline": 55.85, "dggn": 61.46}}


def table_row(table: dict, el) -> dict:
  """One elevation's row of a {elevation: {column: value}} table, whether its keys are "15.0" (as
  read from JSON) or 15.0."""
  return table.get(str(float(el)), table.get(float(el), {}))


def _shape_fn(graphdef):
  @jax.jit
  def run(p, rgbd, view):
    return apply(graphdef, p, "shape", rgbd[:, None], view[:, None])
  return run


def _render_grid(occ, view, projection, H, W, grid, samples):
  depth, mask = _project_grid(jnp.asarray(occ, jnp.float32), jnp.asarray(view), jnp.asarray(projection),
                              H, W, grid, samples)
  return np.asarray(depth), np.asarray(mask)


@functools.partial(jax.jit, static_argnums=(3, 4, 5, 6))  # one program, not ~100 eager ones
def _project_grid(occ, view, projection, H, W, grid, samples):
  cam = geometry.Camera(view=view, projection=projection, height=H, width=W)
  out = projector.project(occ, cam, grid, num_samples=samples, depth_mode="hard")
  return out.depth, out.mask


_draw_gripper = jax.jit(pregrasp.draw_gripper, static_argnames="gripper")


def figure_shapes(pipe, scenes, views, shape_params, path: Path, max_scenes: int = 4) -> Path:
  """Per test scene: input RGB and depth, predicted vs true depth and silhouette in the input view,
  and predicted vs ground-truth voxels seen from a novel view (60 deg elevation, opposite side)."""
  cfg = pipe.recipe.model
  graphdef, _ = build(pipe.model_config("dggn"), abstract=True)
  shape = _shape_fn(graphdef)
  angles = pipe.view_angles(scenes[0].scene_id)
  v_in = int(np.flatnonzero(np.isclose(angles[:, 1], 15.0))[0]) if np.any(np.isclose(angles[:, 1], 15.0)) else 0
  novel = np.flatnonzero(np.isclose(angles[:, 1], angles[:, 1].max()))
  v_novel = int(novel[len(novel) // 2])
  idx = _one_per_category(scenes, max_scenes)
  gt = pipe.voxels([scenes[i].scene_id for i in idx])
  H, W = views.depth.shape[-2:]
  near, far = views.near, views.far
  rows, labels = [], []
  for k, i in enumerate(idx):
    rgbd = preprocess_rgbd(views.rgb[i:i + 1, v_in], views.depth[i:i + 1, v_in], near, far)
    occ = np.asarray(shape(shape_params, rgbd, views.view[i:i + 1, v_in]))[0]
    d_pred, m_pred = _render_grid(occ, views.view[i, v_in], views.projection[i, v_in], H, W, cfg.voxel_grid,
                                  cfg.num_samples)
    nv, npj = views.view[i, v_novel], views.projection[i, v_novel]
    d_vox, _ = _render_grid(occ, nv, npj, H, W, cfg.voxel_grid, cfg.num_samples)
    d_gt, _ = _render_grid(gt[k].astype(np.float32), nv, npj, H, W, cfg.voxel_grid, cfg.num_samples)
    depth = np.asarray(views.depth[i, v_in])
    rows.append([np.asarray(views.rgb[i, v_in]), viz.depth_to_rgb(depth, near, far),
                 viz.depth_to_rgb(d_pred, near, far), viz.mask_to_rgb(np.asarray(views.mask[i, v_in]) > 0),
                 viz.mask_to_rgb(m_pred), viz.depth_to_rgb(d_vox, near, far), viz.depth_to_rgb(d_gt, near, far)])
    labels.append(f"{scenes[i].category}")
  cols = ["input RGB", "input depth", "pred. depth", "true mask", "pred. mask", "pred. voxels*", "true voxels*"]
  img = viz.image_grid(rows, labels, cols, scale=max(1, 192 // W))
  return viz.save_png(img, path)


def _one_per_category(scenes, n: int) -> list[int]:
  seen, out = set(), []
  for i, s in enumerate(scenes):
    if s.category not in seen:
      seen.add(s.category)
      out.append(i)
  return out[:n]


def _per_category(categories: np.ndarray, ok: np.ndarray, per_label: int = 1) -> list[int]:
  """Row indices: for every category present (in table order), its first ``per_label``
  successes and failures."""
  out = []
  for c in category_order(set(categories.tolist())):
    mine = categories == c
    out += list(np.flatnonzero(mine & ok)[:per_label]) + list(np.flatnonzero(mine & ~ok)[:per_label])
  return out


def figure_local_views(pipe, scenes, views, grasps, path: Path, per_label: int = 1) -> Path:
  """Successful and failed evaluation grasps: the grasp in the input view (the pre-grasp image, the
  open gripper drawn in by ``dggn_jax.pregrasp``, when the model sees it so; the dot marks the grasp
  centre), and DGGN's local 48x48 depth and silhouette from the predicted grid next to the same from
  the true grid."""
  cfg = pipe.recipe.model
  graphdef, _ = build(pipe.model_config("dggn"), abstract=True)
  params = pipe.params("dggn", "outcome")
  shape = _shape_fn(graphdef)
  local = jax.jit(lambda p, occ, a: apply(graphdef, p, "local_view", occ, a))
  angles = pipe.view_angles(scenes[0].scene_id)
  v = int(np.flatnonzero(np.isclose(angles[:, 1], 45.0))[0]) if np.any(np.isclose(angles[:, 1], 45.0)) else 0
  labels = np.asarray(grasps.label) > 0.5
  picks = _per_category(np.array([scenes[int(i)].category for i in np.asarray(grasps.scene)]), labels, per_label)
  H, W = views.depth.shape[-2:]
  rows, names = [], []
  for g in picks:
    s = int(grasps.scene[g])
    a = np.asarray(grasps.action[g])
    rgbd = preprocess_rgbd(views.rgb[s:s + 1, v], views.depth[s:s + 1, v], views.near, views.far)
    occ = shape(params, rgbd, views.view[s:s + 1, v])
    gt = jnp.asarray(pipe.voxels([scenes[s].scene_id]).astype(np.float32))
    lp = np.asarray(local(params, occ, a[None]))[0]
    lt = np.asarray(local(params, gt, a[None]))[0]
    px = viz.project_points(np.asarray(views.view[s, v]), np.asarray(views.projection[s, v]), a[None, :3], H, W)
    img = np.asarray(views.rgb[s, v])
    if cfg.pregrasp == "gripper":  # what the state encoder saw: the gripper drawn in
      drawn = _draw_gripper(rgbd[0], views.view[s, v], views.projection[s, v], jnp.asarray(a),
                                    gripper=cfg.hand)
      img = np.round((np.asarray(drawn[..., :3]) + 0.5) * 255.0).astype(np.uint8)
    scene_img = viz.draw_trajectory(img, px, np.array([labels[g]]), scale=1)
    to_rgb = lambda x: viz.colormap(x[..., 0] + 0.5)
    rows.append([scene_img, to_rgb(lp), viz.mask_to_rgb(lp[..., 1]), to_rgb(lt), viz.mask_to_rgb(lt[..., 1])])
    names.append(f"{scenes[s].category} {'success' if labels[g] else 'failure'}")
  first = "pre-grasp image" if cfg.pregrasp == "gripper" else "grasp (static scene)"
  img = viz.image_grid(rows, names, [first, "local depth (pred.)", "local mask (pred.)",
                                     "local depth (true)", "local mask (true)"], scale=max(1, 144 // W))
  return viz.save_png(img, path)


def figure_planning(pipe, scenes, views, path: Path, model: str = "dggn", planner: str | None = None,
                    n: int = 6) -> Path | None:
  """Planning trajectories drawn on the view each search saw: blue start (a failed grasp), red
  executed failures, green the success; successful searches first."""
  f = layout.trajectories_file(pipe.workdir)
  if not f.exists():
    return None
  with np.load(f) as z:
    data = dict(z)
  planners = sorted({k.split("__")[1] for k in data if k.startswith(f"{model}__") and k.endswith("__actions")})
  if not planners:
    return None
  planner = planner or planners[0]
  acts, outs = data[f"{model}__{planner}__actions"], data[f"{model}__{planner}__outcomes"]
  ok = outs.any(0)
  order = _per_category(np.array([scenes[int(i)].category for i in data["scene"]]), ok)
  H, W = views.depth.shape[-2:]
  rows, names = [], []
  for m in order:
    s, v = int(data["scene"][m]), int(data["view"][m])
    steps = np.isfinite(acts[:, m, 0])
    if ok[m]:
      steps &= np.arange(len(steps)) <= np.flatnonzero(outs[:, m])[0]
    pts = np.concatenate([data["initial_action"][m][None, :3], acts[steps, m, :3]])
    px = viz.project_points(np.asarray(views.view[s, v]), np.asarray(views.projection[s, v]), pts, H, W)
    rows.append([viz.draw_trajectory(np.asarray(views.rgb[s, v]), px,
                                     np.concatenate([[False], outs[steps, m]]), scale=max(1, 256 // W))])
    names.append(f"{scenes[s].category} {'ok' if ok[m] else 'fail'} ({int(steps.sum())} st.)")
  return viz.save_png(viz.image_grid(rows, names, None, scale=1), path)


def figure_accuracy(evaluation: dict, path: Path) -> Path:
  """Accuracy by elevation (mean over seeds, error bars their std, the paper's figures beside)."""
  out, spread = evaluation["outcome"], evaluation.get("outcome_std", {})
  els = sorted(float(e) for e in out["dggn"])
  series = {}
  for m in ("baseline", "dggn", "oracle"):
    if m in out:
      sd = [table_row(spread.get(m, {}), e).get("all") for e in els]
      series[NAMES[m]] = (els, [table_row(out[m], e)["all"] for e in els], sd if any(v is not None for v in sd) else None)
  paper = {NAMES[m]: {float(e): v for e, v in PAPER["outcome"][m].items()} for m in ("baseline", "dggn")}
  return charts.elevation_chart(series, path, title="outcome accuracy (all categories) by elevation",
                                paper=paper)


def figure_categories(evaluation: dict, path: Path) -> Path:
  """Accuracy by category at the first elevation, with the grasps behind each column."""
  out, spread = evaluation["outcome"], evaluation.get("outcome_std", {})
  el = sorted(float(e) for e in out["dggn"])[0]
  grasps = evaluation.get("eval_grasps", {})
  cats = category_order(list(grasps) + list(CATEGORIES)) + ["all"]
  series = {}
  for m in ("baseline", "dggn", "oracle"):
    if m in out:
      sd = [table_row(spread.get(m, {}), el).get(c) for c in cats]
      series[NAMES[m]] = ([table_row(out[m], el).get(c) for c in cats], sd if any(v is not None for v in sd) else None)
  counts = [grasps.get(c, 0) if c != "all" else sum(grasps.values()) for c in cats]
  return charts.category_bars(cats, series, path, title=f"accuracy by category at {el:g} deg",
                              ylabel="accuracy (%)", chance=50.0, counts=counts)


def figure_paired(evaluation: dict, path: Path) -> Path | None:
  """The paired DGGN-minus-baseline difference per elevation with its 95 % interval."""
  rows = {f"{float(el):g} deg": (p["mean"], p["low"], p["high"]) for el, p in evaluation.get("paired", {}).items()
          if p.get("low") is not None}
  if not rows:
    return None
  return charts.interval_chart(rows, path, title="DGGN minus baseline CNN, paired by training seed (95 % t interval)",
                               xlabel="accuracy difference (points)")


def figure_planning_bars(planning: dict, path: Path) -> Path:
  """Planning success by category, one chart per planner (the last one's file is returned)."""
  counts = planning.get("searches_by_category", {})
  paths = []
  for planner, t in planning["tables"].items():
    cats = category_order(t["dggn"]) + ["all"]
    series = {}
    for m in ("baseline", "dggn"):
      sd = t[m].get("spread", {}).get("std", {})
      series[NAMES[m]] = ([t[m].get(c) for c in cats], [sd.get(c) for c in cats] if sd else None)
    target = path if len(planning["tables"]) == 1 else path.with_name(f"{path.stem}_{planner}{path.suffix}")
    paths.append(charts.category_bars(cats, series, target, title=f"planning success with {planner}",
                                      ylabel="success (%)", counts=[counts.get(c, sum(counts.values()) if c == "all" else 0)
                                                                   for c in cats] if counts else None))
  return paths


def figure_training(pipe, path: Path) -> Path | None:
  """Loss curves of every training run, the seeds of one network in one panel."""
  panels = []
  for model, stage, title in (("dggn", "shape", "shape network"), ("dggn", "outcome", "DGGN outcome"),
                              ("baseline", "outcome", "baseline CNN outcome"),
                              ("oracle", "outcome", "oracle outcome (true voxels)")):
    series: dict = {}
    for seed in pipe.seeds(stage):
      rows = run_metrics(pipe.run_dir(model, stage, seed))
      for split in ("train", "val"):
        r = [x for x in rows if x.get("split") == split and "loss" in x]
        if r:
          series.setdefault(split, []).append(([x["step"] for x in r], [x["loss"] for x in r]))
    if series:
      panels.append((title, series))
  return charts.training_curves(panels, path) if panels else None


def run_metrics(run: Path) -> list[dict]:
  """The rows of a training run's metrics.jsonl (none if it has not logged)."""
  f = run / "metrics.jsonl"
  return [json.loads(line) for line in f.read_text().splitlines() if line.strip()] if f.exists() else []


