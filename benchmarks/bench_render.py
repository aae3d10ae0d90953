"""Render throughput: C MuJoCo ray casting (one process, all cores) and, optionally, mujoco.mjx.ray.

    python benchmarks/bench_render.py                       # CPU -> benchmarks/results/render_cpu.json
    python benchmarks/bench_render.py --backend mjx --out benchmarks/results/render_mjx_gpu.json

The scene is a revolved bowl (concave, like the data set's bowls and cups) of 8 x ``sections``
triangles on the table, seen by the 32 rig cameras (128 x 128). Needs only numpy, mujoco, jax and
this package (no trimesh), so it runs on the device machine from the working tree
(``PYTHONPATH=src``). Times are medians over repeats after a warm-up; the mjx backend reports its
compile time separately and always runs the C baseline in the same process for comparison.
"""

from __future__ import annotations

import argparse
import json
import math
import multiprocessing
import os
import platform
import statistics
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "src"))

from dggn_jax import render, voxelize  # noqa: E402
from dggn_jax.geometry import Camera  # noqa: E402
from dggn_jax.io import atomic_write_json  # noqa: E402
from dggn_jax.objects.asset import ObjectAsset  # noqa: E402
from dggn_jax.rig import DEFAULT_RIG  # noqa: E402
from dggn_jax.scene import ObjectPose  # noqa: E402

BOWL_PROFILE = ((0.0, 0.0), (0.05, 0.0), (0.08, 0.06), (0.072, 0.06), (0.045, 0.008), (0.0, 0.008))


def revolve(profile, sections: int) -> tuple[np.ndarray, np.ndarray]:
  """Closed mesh of a (r, z) profile revolved about z; profile ends on the axis (r = 0)."""
  prof = np.asarray(profile, np.float64)
  ang = 2 * math.pi * np.arange(sections) / sections
  verts, rings = [], []
  for r, z in prof:
    if r == 0.0:
      rings.append([len(verts)] * sections)
      verts.append([0.0, 0.0, z])
    else:
      rings.append(list(range(len(verts), len(verts) + sections)))
      verts.extend([[r * math.cos(a), r * math.sin(a), z] for a in ang])
  faces = []
  for a, b in zip(rings[:-1], rings[1:]):
    for k in range(sections):
      k1 = (k + 1) % sections
      if a[k] != a[k1]:
        faces.append([a[k], a[k1], b[k1]] if b[k] == b[k1] else [a[k], a[k1], b[k]])
      if b[k] != b[k1] and a[k] != a[k1]:
        faces.append([b[k], a[k1], b[k1]])
      elif b[k] != b[k1]:
        faces.append([a[k], b[k1], b[k]])
  return np.asarray(verts), np.asarray(faces, np.int32)


def bowl(sections: int) -> ObjectAsset:
  v, f = revolve(BOWL_PROFILE, sections)
  return ObjectAsset(f"bowl{len(f)}", "bowl", v, f, (v,), mass=0.2)


def scene_cameras(seed: int) -> tuple[ObjectPose, Camera]:
  rng = np.random.default_rng(seed)
  yaw = rng.uniform(-math.pi, math.pi)
  xy = rng.uniform(-0.03, 0.03, size=2)
  pose = ObjectPose((float(xy[0]), float(xy[1]), 0.0), (math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)))
  v, p, _ = render.rig_cameras_np(DEFAULT_RIG, rng, np.array([xy[0], xy[1], 0.03]))
  return pose, Camera(view=v, projection=p, height=DEFAULT_RIG.height, width=DEFAULT_RIG.width)


def _c_scene(job) -> tuple[int, float]:
  """Worker: render one scene's 32 views with C MuJoCo; returns (images, seconds)."""
  sections, seed = job
  asset = bowl(sections)
  pose, cams = scene_cameras(seed)
  t = time.perf_counter()
  out = render.render_views(asset, pose, cams)
  return len(out["depth"]), time.perf_counter() - t


def bench_c_single(sections: int, scenes: int) -> dict:
  _c_scene((sections, 999))  # warm-up
  per_image = []
  for s in range(scenes):
    n, dt = _c_scene((sections, s))
    per_image.append(dt / n)
  asset = bowl(sections)
  pose, _ = scene_cameras(0)
  vt = []
  for _ in range(5):
    t = time.perf_counter()
    voxelize.voxelize(asset, pose)
    vt.append(time.perf_counter() - t)
  return {"triangles": int(len(asset.visual_faces)), "scenes": scenes,
          "ms_per_image": round(1e3 * statistics.median(per_image), 3),
          "images_per_s": round(1.0 / statistics.median(per_image), 1),
          "voxelize_ms_per_scene": round(1e3 * statistics.median(vt), 3)}


def bench_c_pool(sections: int, scenes: int, workers: int) -> dict:
  ctx = multiprocessing.get_context("spawn")
  with ctx.Pool(workers) as pool:
    pool.map(_c_scene, [(sections, 999)] * workers)  # warm-up: imports in every worker
    t = time.perf_counter()
    results = pool.map(_c_scene, [(sections, s) for s in range(scenes)], chunksize=1)
    wall = time.perf_counter() - t
  images = sum(n for n, _ in results)
  return {"triangles": int(len(bowl(sections).visual_faces)), "workers": workers, "scenes": scenes,
          "images": images, "seconds": round(wall, 3), "images_per_s": round(images / wall, 1),
          "ms_per_image_wall": round(1e3 * wall / images, 3)}


def bench_mjx(sections: int, repeats: int, chunk: int) -> dict:
  import jax
  import jax.numpy as jnp
  asset = bowl(sections)
  pose, cams = scene_cameras(0)
  model, data, gid_obj = render.render_model(asset, pose, for_mjx=True)
  t = time.perf_counter()
  cast = render.mjx_depth_fn(model, data, chunk=chunk)
  H, W = cams.height, cams.width
  rays = [render.pixel_rays_np(v, p, H, W) for v, p in zip(np.asarray(cams.view), np.asarray(cams.projection))]
  origins = jnp.asarray(np.concatenate([np.broadcast_to(o, (H * W, 3)) for o, _ in rays]), jnp.float32)
  dirs = jnp.asarray(np.concatenate([d.reshape(-1, 3) for _, d in rays]), jnp.float32)
  xpos = jnp.asarray(data.geom_xpos, jnp.float32)
  xmat = jnp.asarray(data.geom_xmat.reshape(-1, 3, 3), jnp.float32)
  jax.block_until_ready(cast(origins, dirs, xpos, xmat))
  compile_s = time.perf_counter() - t
  times = []
  for _ in range(repeats):
    t = time.perf_counter()
    jax.block_until_ready(cast(origins, dirs, xpos, xmat))
    times.append(time.perf_counter() - t)
  n = len(rays)
  # Agreement with the C caster on the same rays.
  dist, gid = (np.asarray(x) for x in cast(origins, dirs, xpos, xmat))
  c = render.render_views(asset, pose, cams)
  far = float(render._clip_planes(np.asarray(cams.projection[0], np.float64))[1])
  hit = (gid >= 0) & (dist >= 0) & (dist <= far)
  depth = np.where(hit, dist, far).reshape(n, H, W)
  return {"triangles": int(len(asset.visual_faces)), "images_per_call": n, "chunk": chunk,
          "compile_s": round(compile_s, 3),
          "ms_per_image": round(1e3 * statistics.median(times) / n, 3),
          "images_per_s": round(n / statistics.median(times), 1),
          "max_abs_depth_diff_vs_c_m": float(np.abs(depth - c["depth"]).max()),
          "frac_pixels_depth_diff_over_1mm": float(np.mean(np.abs(depth - c["depth"]) > 1e-3)),
          "mask_pixels_differing": int(np.sum((hit.reshape(n, H, W) & (gid.reshape(n, H, W) == gid_obj))
                                              != (c["mask"] > 0))),
          "device": str(jax.devices()[0])}


def main(argv=None) -> int:
  p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
  p.add_argument("--backend", choices=("mujoco", "mjx"), default="mujoco")
  p.add_argument("--sections", type=int, nargs="+", default=[32, 128],
                 help="bowl sections; triangles = 8 x sections")
  p.add_argument("--scenes", type=int, default=6, help="scenes (x 32 images) per C measurement")
  p.add_argument("--workers", type=int, default=os.cpu_count() or 1)
  p.add_argument("--repeats", type=int, default=5, help="timed mjx calls")
  p.add_argument("--chunk", type=int, default=16384, help="rays per vmapped mjx.ray batch")
  p.add_argument("--out", default=None)
  args = p.parse_args(argv)
  import mujoco
  from dggn_jax.versions import host_line
  result = {"benchmark": "render", "backend": args.backend, "rig": DEFAULT_RIG.to_dict(),
            "host": {"platform": platform.platform(), "processor": platform.processor(), "cpu": host_line(),
                     "cpu_count": os.cpu_count(), "python": platform.python_version(),
                     "mujoco": mujoco.__version__},
            "c_one_process": [], "c_all_cores": [], "mjx": []}
  for s in args.sections:
    result["c_one_process"].append(bench_c_single(s, args.scenes))
    print(json.dumps(result["c_one_process"][-1]), flush=True)
    result["c_all_cores"].append(bench_c_pool(s, max(args.scenes, 2 * args.workers), args.workers))
    print(json.dumps(result["c_all_cores"][-1]), flush=True)
    if args.backend == "mjx":
      result["mjx"].append(bench_mjx(s, args.repeats, args.chunk))
      print(json.dumps(result["mjx"][-1]), flush=True)
  out = args.out or str(Path(__file__).resolve().parent / "results" /
                        ("render_cpu.json" if args.backend == "mujoco" else "render_mjx.json"))
  atomic_write_json(out, result)
  print(f"wrote {out}")
  return 0


if __name__ == "__main__":
  sys.exit(main())
