"""``dggn render``: static scenes of an object set, their 32-view RGBD + silhouettes and GT voxels.

    dggn render --objects OBJECTS_DIR --out WORKDIR [--scenes-per-object 2] [--seed 0]
                [--views all|train] [--workers N] [--sheet sheet.png]

Writes ``WORKDIR/scenes.json`` (sampled once; a re-run reuses it) and one
``WORKDIR/renders/<scene_id>.npz`` per scene, atomically, with

* rgb uint8 (V, H, W, 3), depth float32 (V, H, W) metres (Z_far = empty), mask uint8 (V, H, W),
* view float32 (V, 4, 4) = T_cam_world, projection float32 (V, 4, 4) (OpenGL), angles float32 (V, 2)
  (azimuth, elevation degrees),
* voxel_fraction float16 (32, 32, 32): inside fraction of each cell of the world grid (4^3
  sub-samples), voxels uint8: GT occupancy, 1 where at least a quarter of the cell is inside
  (``voxelize.GT_OCCUPIED_FRACTION``), grid_lower/grid_upper float64 (3,), and JSON (uint8 bytes) of the scene record and the rig.

Finished scenes are skipped, so an interrupted run resumes; a render that is unreadable (truncated,
bit-flipped) or has non-finite depth, view or projection is rendered again. ``--views train`` keeps
the paper's two training elevations (15 and 45 degrees, Sec. IV-A). Each scene's cameras are drawn from a generator
seeded by (seed, crc32(scene id)), so a scene renders the same whichever worker takes it.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import multiprocessing
import os
import sys
import time
import zlib
from pathlib import Path

import numpy as np

from dggn_jax import layout

TRAIN_ELEVATIONS_DEG = (15.0, 45.0)
FINITE_KEYS = ("depth", "view", "projection")  # a render's arrays whose non-finite values no stage can use
RERENDER = ("rerun the render stage (`dggn reproduce --recipe R --workdir W --stages render`, or `dggn "
            "render`), which renders it again")
BACKENDS = ("mujoco", "mjx")  # ray casters: C MuJoCo (CPU processes), mujoco.mjx.ray (JAX)

_WORKER_SETS: dict = {}


def register(subparsers) -> None:
  p = subparsers.add_parser("render", help="render RGBD + silhouette of a set's scenes from the 32-view rig",
                            description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
  p.add_argument("--objects", required=True, help="object set directory (dggn objects ...)")
  p.add_argument("--out", required=True, help="work directory: scenes.json and renders/ go here")
  p.add_argument("--scenes-per-object", type=int, default=2,
                 help="static scenes (random yaw and position, dropped to rest) per object")
  p.add_argument("--seed", type=int, default=0,
                 help="seed of the scenes' drops and cameras (per scene with its id, see above)")
  p.add_argument("--views", choices=("all", "train"), default="all",
                 help="all 32 rig views, or the 16 of the training elevations (15, 45 deg)")
  p.add_argument("--workers", type=int, default=os.cpu_count() or 1,
                 help="processes rendering scenes in parallel (default: all CPUs)")
  p.add_argument("--backend", choices=BACKENDS, default="mujoco",
                 help="ray caster: C MuJoCo (CPU processes) or mujoco.mjx.ray (JAX, one process)")
  p.add_argument("--image-size", type=int, default=None,
                 help="square image size in pixels (default: the paper's 128; smaller for quick CPU runs)")
  p.add_argument("--sheet", default=None, help="also draw a contact sheet PNG of some rendered views")
  p.add_argument("--no-progress", action="store_true", help="no tqdm progress bar")
  p.set_defaults(func=main)


def main(args) -> int:
  from dggn_jax import workdir_lock
  hold = workdir_lock.hold(workdir_lock.make_workdir(args.out))  # not beside a pipeline run in it
  try:
    return _main(args)
  finally:
    hold.release()


def _main(args) -> int:
  rig = None
  if args.image_size is not None:
    from dggn_jax.rig import DEFAULT_RIG
    if args.image_size < 8:
      raise ValueError(f"--image-size must be >= 8 pixels, got {args.image_size}")
    rig = dataclasses.replace(DEFAULT_RIG, height=args.image_size, width=args.image_size)
  summary = render_workdir(args.objects, args.out, scenes_per_object=args.scenes_per_object,
                           seed=args.seed, views=args.views, workers=args.workers,
                           backend=args.backend, progress=not args.no_progress, rig=rig)
  print(json.dumps(summary, indent=2))
  if args.sheet:
    paths = sorted(layout.renders_dir(args.out).glob("*.npz"))
    print(f"wrote {contact_sheet(paths, args.sheet)}")
  return 0


# --------------------------------------------------------------------------------------------------
# The library loop
# --------------------------------------------------------------------------------------------------


def _load_set(objects_dir):
  try:
    from dggn_jax.objects.sets import ObjectSet
  except ImportError as e:
    raise ValueError(f"dggn_jax.objects.sets is not available ({e}); cannot read {objects_dir}") from e
  return ObjectSet.load(objects_dir)


def view_indices(rig, views: str) -> np.ndarray:
  """Indices into the rig's (elevation-major) views: all, or the paper's training elevations."""
  angles = rig.view_angles_deg()
  if views == "all":
    return np.arange(len(angles))
  if views == "train":
    return np.nonzero(np.isin(angles[:, 1], TRAIN_ELEVATIONS_DEG))[0]
  raise ValueError(f"views must be 'all' or 'train', got {views!r}")


def scene_cameras(rig, scene, asset, seed: int, views: str = "all"):
  """Views (V, 4, 4), projections (V, 4, 4), angles (V, 2) of one scene's rig cameras.

  The rig aims at the centre of the posed object's bounding box (the paper's object centre).
  """
  from dggn_jax import render, scenes
  verts = scenes.posed_vertices(asset, scene.pose)
  center = 0.5 * (verts.min(0) + verts.max(0))
  rng = np.random.default_rng([int(seed), zlib.crc32(scene.scene_id.encode()), 1])
  v, p, a = render.rig_cameras_np(rig, rng, center)
  idx = view_indices(rig, views)
  return v[idx], p[idx], a[idx]


def render_scene_arrays(scene, asset, *, rig, grid, seed: int, views: str = "all",
                        backend: str = "mujoco") -> dict[str, np.ndarray]:
  """Everything stored for one scene (see the module doc), as a dict of arrays."""
  from dggn_jax import render, voxelize
  from dggn_jax.geometry import Camera
  v, p, a = scene_cameras(rig, scene, asset, seed, views)
  out = render.render_scene(scene, asset, Camera(view=v, projection=p, height=rig.height,
                                                 width=rig.width), backend=backend)
  frac = voxelize.voxelize_scene(scene, asset, grid, samples_per_axis=voxelize.GT_SAMPLES_PER_AXIS)
  out.update(angles=a, voxels=(frac >= voxelize.GT_OCCUPIED_FRACTION).astype(np.uint8),
             voxel_fraction=frac.astype(np.float16),
             grid_lower=np.asarray(grid.lower, np.float64), grid_upper=np.asarray(grid.upper, np.float64),
             scene=np.frombuffer(json.dumps(scene.to_dict(), sort_keys=True).encode(), np.uint8),
             rig=np.frombuffer(json.dumps(rig.to_dict(), sort_keys=True).encode(), np.uint8))
  return out


def read_render(path, keys=None) -> dict[str, np.ndarray]:
  """The arrays ``keys`` (default: all) of the render at ``path``; a ValueError naming the file and
  the fix where it is unreadable or its depth, view or projection is not finite (NaN depth trains
  to a NaN loss and evaluates to chance without an error)."""
  from dggn_jax.io import read_npz
  arrays = read_npz(path, keys, RERENDER)
  bad = [k for k in FINITE_KEYS if k in arrays and not np.isfinite(arrays[k]).all()]
  if bad:
    raise ValueError(f"{path} has non-finite values in {' and '.join(bad)}; {RERENDER}")
  return arrays


def _broken_renders(paths) -> dict[Path, str]:
  """Of the existing renders ``paths``, those that ``read_render`` refuses, with why: the render
  stage renders them again (reading every array: 0.3 s for the quickstart's 42 scenes of 64 px)."""
  broken = {}
  for path in paths:
    try:
      read_render(path)
    except ValueError as e:
      broken[path] = str(e).split("; ")[0]
  return broken


def _render_task(task) -> tuple[str, int, float]:
  """Worker: render one scene to its npz. task = (objects_dir, scene dict, out path, seed, views,
  backend, rig dict, grid dict). Returns (scene_id, images, seconds)."""
  from dggn_jax.geometry import VoxelGrid
  from dggn_jax.io import atomic_write_npz
  from dggn_jax.rig import CameraRig
  from dggn_jax.scenes import Scene
  objects_dir, scene_d, out_path, seed, views, backend, rig_d, grid_d = task
  t0 = time.perf_counter()
  if objects_dir not in _WORKER_SETS:
    _WORKER_SETS[objects_dir] = _load_set(objects_dir)
  scene = Scene.from_dict(scene_d)
  asset = _WORKER_SETS[objects_dir].asset(scene.object_name)
  arrays = render_scene_arrays(scene, asset, rig=CameraRig.from_dict(rig_d),
                               grid=VoxelGrid.from_dict(grid_d), seed=seed, views=views, backend=backend)
  atomic_write_npz(out_path, compress=True, **arrays)
  return scene.scene_id, int(arrays["depth"].shape[0]), time.perf_counter() - t0


def _scenes_for(workdir: Path, object_set, objects_dir, scenes_per_object: int, seed: int, grid):
  from dggn_jax import scenes as scenes_lib
  path = layout.scenes_file(workdir)
  meta = {"seed": int(seed), "scenes_per_object": int(scenes_per_object),
          "objects": [e.name for e in object_set.entries], "grid": grid.to_dict()}
  if path.exists():
    old = scenes_lib.load_scenes_meta(path)
    for k in ("seed", "scenes_per_object", "objects"):
      if old.get(k) != meta[k]:
        raise ValueError(f"{path} was sampled with {k}={old.get(k)!r}, not {meta[k]!r}; "
                         "use another --out or delete it")
    return scenes_lib.load_scenes(path)
  found = scenes_lib.sample_scenes(object_set, scenes_per_object, seed, grid=grid)
  scenes_lib.save_scenes(path, found, objects_dir=str(objects_dir), **meta)
  return found


def render_workdir(objects_dir, workdir, *, scenes_per_object: int = 2, seed: int = 0,
                   views: str = "all", workers: int = 1, backend: str = "mujoco",
                   progress: bool = True, object_set=None, rig=None, grid=None) -> dict:
  """Sample (or reuse) the scenes of ``objects_dir`` and render every unfinished one.

  ``object_set`` may be given directly (it is then used in this process only: workers must be 1).
  Returns a summary dict: scenes, rendered, skipped, images, seconds, images_per_s.
  """
  from dggn_jax.rig import DEFAULT_GRID, DEFAULT_RIG
  rig = DEFAULT_RIG if rig is None else rig
  grid = DEFAULT_GRID if grid is None else grid
  workers = int(workers)
  if workers < 1:
    raise ValueError(f"workers must be >= 1, got {workers}")
  if backend not in BACKENDS:
    raise ValueError(f"backend must be {' or '.join(map(repr, BACKENDS))}, got {backend!r}")
  if backend == "mjx" and workers != 1:
    workers = 1  # one JAX process owns the accelerator
  if object_set is not None and workers != 1:
    raise ValueError("an in-memory object_set needs workers=1 (workers load the set from its directory)")
  view_indices(rig, views)  # validate early
  workdir = Path(workdir)
  object_set = _load_set(objects_dir) if object_set is None else object_set
  all_scenes = _scenes_for(workdir, object_set, objects_dir, scenes_per_object, seed, grid)
  out_dir = layout.renders_dir(workdir)
  done = [p for p in (layout.render_file(workdir, s.scene_id) for s in all_scenes) if p.exists()]
  broken = _broken_renders(done)
  for path, why in broken.items():
    print(f"render: rendering {path.name} again: {why}", file=sys.stderr, flush=True)
  done = [p for p in done if p not in broken]
  if done:  # a resumed run must not mix two rigs in one workdir
    earlier = json.loads(bytes(read_render(done[0], ("rig",))["rig"]).decode())
    if earlier != json.loads(json.dumps(rig.to_dict())):
      raise ValueError(f"{done[0]} was rendered with another camera rig ({earlier['height']}x"
                       f"{earlier['width']} px, ...); render into a new workdir or delete {out_dir}")
  todo = [s for s in all_scenes if layout.render_file(workdir, s.scene_id) not in done]
  tasks = [(str(objects_dir), s.to_dict(), str(layout.render_file(workdir, s.scene_id)), int(seed), views,
            backend, rig.to_dict(), grid.to_dict()) for s in todo]
  _WORKER_SETS[str(objects_dir)] = object_set  # the in-process path (workers == 1) reuses it
  from tqdm import tqdm
  t0 = time.perf_counter()
  images = 0
  bar = tqdm(total=len(tasks) * len(view_indices(rig, views)), unit="img", disable=not progress,
             desc="render")
  if workers == 1 or len(tasks) <= 1:
    results = map(_render_task, tasks)
    for _, n, _ in results:
      images += n
      bar.update(n)
  else:
    ctx = multiprocessing.get_context("spawn")  # no fork of a process that may hold JAX threads
    with ctx.Pool(min(workers, len(tasks))) as pool:
      for _, n, _ in pool.imap_unordered(_render_task, tasks):
        images += n
        bar.update(n)
  bar.close()
  dt = time.perf_counter() - t0
  return {"scenes": len(all_scenes), "rendered": len(tasks), "skipped": len(all_scenes) - len(tasks),
          **({"rendered_again": sorted(p.stem for p in broken)} if broken else {}),
          "images": images, "seconds": round(dt, 3),
          "images_per_s": round(images / dt, 1) if images and dt > 0 else None,
          "workers": workers, "backend": backend, "views": views}


# --------------------------------------------------------------------------------------------------
# Contact sheet
# --------------------------------------------------------------------------------------------------


def contact_sheet(npz_paths, png_path, *, max_scenes: int = 4, max_views: int = 4) -> Path:
  """A PNG grid: one row per (scene, view), columns rgb | depth (near dark) | mask.

  Views are spread over the stored (elevation-major) ones, so they mix azimuths and elevations.
  """
  from PIL import Image, ImageDraw
  from dggn_jax.io import atomic_open
  paths = list(npz_paths)[:max_scenes]
  if not paths:
    raise ValueError("no rendered scenes to draw")
  rows = []
  for path in paths:
    with np.load(path) as z:
      rgb, depth, mask, angles = z["rgb"], z["depth"], z["mask"], z["angles"]
      far = float(depth.max())
    picks = np.linspace(0, len(rgb) - 1, min(max_views, len(rgb))).round().astype(int)
    for i in picks:
      d = depth[i]
      lo = float(d[mask[i] > 0].min()) if mask[i].any() else float(d.min())
      dn = np.clip((d - lo) / max(far - lo, 1e-6), 0, 1)
      dimg = np.repeat((dn * 255).astype(np.uint8)[..., None], 3, -1)
      mimg = np.repeat((mask[i] * 255).astype(np.uint8)[..., None], 3, -1)
      row = Image.fromarray(np.concatenate([rgb[i], dimg, mimg], axis=1))
      ImageDraw.Draw(row).text((2, 2), f"{Path(path).stem} az{angles[i, 0]:.0f} el{angles[i, 1]:.0f}",
                               fill=(255, 255, 0))
      rows.append(np.asarray(row))
  sheet = Image.fromarray(np.concatenate(rows, axis=0))
  with atomic_open(png_path, "wb") as fh:
    sheet.save(fh, format="PNG")
  return Path(png_path)


@dataclasses.dataclass(frozen=True)
class _Entry:  # for callers that hold assets in memory (tests, notebooks)
  name: str
  category: str
  split: str


class InMemorySet:
  """A minimal object set over ObjectAssets (``entries`` + ``asset(name)``), e.g. for tests."""

  def __init__(self, assets, split: str = "train"):
    self._assets = {a.name: a for a in assets}
    self.entries = [_Entry(a.name, a.category, split) for a in assets]

  def asset(self, name):
    if name not in self._assets:
      raise ValueError(f"no object {name!r} in this set")
    return self._assets[name]
