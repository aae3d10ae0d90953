"""Load a workdir's renders (``dggn render``) and grasp shards (``dggn label``) as StageData.

Renders: ``WORKDIR/renders/<scene_id>.npz``; scenes and their splits: ``WORKDIR/scenes.json``;
training grasps: ``WORKDIR/labels/shard_<scene_id>.npz`` of the train scenes; validation grasps:
the val scenes' balanced sets in ``WORKDIR/labels_eval/`` (built exactly like the test sets, so
that model selection sees what the test will; schema in ``dggn_jax.data.schema``). Grasps whose
simulation went invalid are dropped (their label means nothing); grasps that started in collision
keep their failure label, as a real gripper would fail there too.
"""

from __future__ import annotations

from pathlib import Path

import jax.numpy as jnp
import numpy as np

from dggn_jax import geometry, layout
from dggn_jax.io import read_npz
from dggn_jax.render_cli import read_render
from dggn_jax.scenes import load_scenes
from dggn_jax.train.loop import StageData
from dggn_jax.train.steps import Grasps, SceneViews


def _render_path(workdir: Path, scene_id: str) -> Path:
  path = layout.render_file(workdir, scene_id)
  if not path.exists():
    raise FileNotFoundError(f"scene {scene_id} has no render at {path}; run `dggn render` first")
  return path


def _train_val_scenes(workdir: Path):
  """The workdir's train and val scenes (the test split is left to evaluation), in file order."""
  return [s for s in load_scenes(layout.scenes_file(workdir)) if s.split in ("train", "val")]


def load_renders(workdir: str | Path, scene_ids: list[str]) -> tuple[SceneViews, np.ndarray]:
  """SceneViews of the given scenes (in that order) and the (V,) elevation of each view index."""
  workdir = Path(workdir)
  arrays = {k: [] for k in ("rgb", "depth", "mask", "view", "projection")}
  elevations = None
  for sid in scene_ids:
    path = _render_path(workdir, sid)
    z = read_render(path, (*arrays, "angles"))
    for k in arrays:
      arrays[k].append(z[k])
    el = z["angles"][:, 1]
    if elevations is None:
      elevations = el
    elif not np.array_equal(el, elevations):
      raise ValueError(f"{path} has other views than the first scene; render all scenes with one rig")
  if not scene_ids:
    raise ValueError(f"no scenes to load from {workdir}")
  proj = np.stack(arrays["projection"])
  near, far = (float(x) for x in geometry.clip_planes(jnp.asarray(proj[0, 0])))
  views = SceneViews(rgb=jnp.asarray(np.stack(arrays["rgb"])), depth=jnp.asarray(np.stack(arrays["depth"])),
                     mask=jnp.asarray(np.stack(arrays["mask"])), view=jnp.asarray(np.stack(arrays["view"])),
                     projection=jnp.asarray(proj), near=near, far=far)
  return views, elevations


def render_size(workdir: str | Path) -> int:
  """Image size (px) of a workdir's renders, read from the first train or val scene's file alone."""
  workdir = Path(workdir)
  scenes = _train_val_scenes(workdir)
  if not scenes:
    raise ValueError(f"no train or val scenes in {layout.scenes_file(workdir)}")
  return int(read_render(_render_path(workdir, scenes[0].scene_id), ("rgb",))["rgb"].shape[1])  # (V, H, W, 3)


def load_grasps(workdir: str | Path, scene_ids: list[str], balanced: bool = False) -> Grasps:
  """All valid grasps of the given scenes (from ``W/labels``; ``balanced``: ``W/labels_eval``);
  ``scene`` indexes into ``scene_ids``."""
  scene, action, label = [], [], []
  for i, sid in enumerate(scene_ids):
    path = layout.shard_file(workdir, sid, balanced)
    if not path.exists():
      what = "balanced evaluation set" if balanced else "grasp labels"
      how = "`dggn reproduce --stages eval_label` (or `dggn label --balanced`)" if balanced else "`dggn label`"
      raise FileNotFoundError(f"scene {sid} has no {what} at {path}; run {how} first")
    z = read_npz(path, ("valid", "action", "label"), _relabel_fix(balanced))
    keep = z["valid"].astype(bool)
    action.append(z["action"][keep])
    label.append(z["label"][keep])
    scene.append(np.full(int(keep.sum()), i, np.int32))
  return Grasps(scene=jnp.asarray(np.concatenate(scene)), action=jnp.asarray(np.concatenate(action)),
                label=jnp.asarray(np.concatenate(label).astype(np.float32)))


def _relabel_fix(balanced: bool) -> str:
  """What to do about an unreadable shard: its label stage relabels it (``label_scenes``)."""
  stage = "eval_label" if balanced else "label"
  return f"rerun the {stage} stage (`dggn reproduce --recipe R --workdir W --stages {stage}`), which labels it again"


def load_voxels(workdir: str | Path, scene_ids: list[str]) -> np.ndarray:
  """(S, R, R, R) uint8 true voxel grids of the given scenes (from their renders)."""
  out = []
  for sid in scene_ids:
    out.append(np.asarray(read_render(_render_path(Path(workdir), sid), ("voxels",))["voxels"], np.uint8))
  return np.stack(out)


def load_stage_data(workdir: str | Path, *, grasps: bool = True) -> StageData:
  """Train and validation data of a workdir (the test split is left to evaluation)."""
  workdir = Path(workdir)
  scenes = _train_val_scenes(workdir)
  ids = [s.scene_id for s in scenes]
  views, elevations = load_renders(workdir, ids)
  split = np.array([s.split for s in scenes])
  data = StageData(views=views, view_elevations=elevations, train_scenes=np.nonzero(split == "train")[0],
                   val_scenes=np.nonzero(split == "val")[0], voxels=load_voxels(workdir, ids))
  return add_grasps(data, workdir) if grasps else data


def add_grasps(data: StageData, workdir: str | Path) -> StageData:
  """``data`` (loaded without grasps) with the train scenes' grasps (``W/labels``) and the val
  scenes' balanced sets (``W/labels_eval``); ``scene`` indexes ``data.views``."""
  scenes = _train_val_scenes(Path(workdir))
  ids = [s.scene_id for s in scenes]
  sets = []
  for idx, balanced in ((data.train_scenes, False), (data.val_scenes, True)):
    g = load_grasps(workdir, [ids[i] for i in idx], balanced=balanced)
    sets.append(Grasps(scene=jnp.asarray(np.asarray(idx, np.int32)[np.asarray(g.scene)]), action=g.action,
                       label=g.label))
  data.train_grasps, data.val_grasps = sets
  return data
