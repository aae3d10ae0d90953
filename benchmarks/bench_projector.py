"""Throughput of the depth/silhouette projector: impl="xla" vs impl="pallas" vs PyTorch grid_sample.

GPU (the figures that mean something):

  PYTHONPATH=src python benchmarks/bench_projector.py --mode gpu --out projector_h100.json

B = 256 volumes x 4 views; global view 128 x 128 pixels x 64 samples (the rig camera), local
gripper view 48 x 48 x 64. Forward (depth + mask) and forward+backward (value_and_grad of a
weighted sum of blend depth and mask w.r.t. the occupancy), compile time apart from run time,
warm-up, repeats, medians (block_until_ready). PyTorch runs the same math with
``torch.nn.functional.grid_sample`` (5-D input: trilinear, zeros padding, align_corners=False =
our cell-centred convention) in a subprocess of the same run (so the two frameworks' CUDA
libraries and allocators stay apart); its outputs and gradients are compared with ours.

Variants of ours:
  xla                  project(impl="xla")
  pallas               project(impl="pallas") as projector.py has it (kernel defaults, 1-D ray
                       blocks, XLA scatter-add backward)
  pallas_tuned         the fastest kernel configuration of a small sweep (arithmetic, corner table,
                       pixel tiles, block size, warps), XLA backward
  pallas_tuned_pbwd    the same plus the Pallas atomic-add backward (projector_pallas.scatter_one_sample)
The last two stand for a proposed two-line change to projector.py and are emulated here by
swapping ``projector_pallas.march`` / ``projector._scatter_one_sample`` while tracing.

CPU (runs anywhere, small batch, xla only; absolute times mean little, ratios are reported):

  PYTHONPATH=src python benchmarks/bench_projector.py --mode cpu

BENCH_PROJECTOR_DRY_RUN=1 lets --mode gpu run on a CPU (Pallas in interpret mode, use a tiny
--batch/--samples) to check the script itself before spending GPU time.
"""

from __future__ import annotations

import os

os.environ.setdefault("XLA_PYTHON_CLIENT_PREALLOCATE", "false")  # leave memory to the torch run

import argparse
import contextlib
import functools
import json
import pathlib
import platform
import subprocess
import sys
import tempfile
import time

import numpy as np

FLOOR_NOTE = ("~1.07e9 trilinear samples per global batch (256 x 4 x 128^2 x 64), about 1 ms of "
              "fp32 issue on an H100")
TARGETS = {"global_fwd_ms": 3.0, "global_fwdbwd_ms": 10.0}


def _log(*a):
  print(*a, flush=True)


# --------------------------------------------------------------------------------------------------
# Scene: smooth random blobs on the table and rig / gripper cameras
# --------------------------------------------------------------------------------------------------


def make_occupancy(grid, batch: int, seed: int) -> np.ndarray:
  """(B, R, R, R) float32 in [0, 1): each volume holds 2-4 soft ellipsoids near the grid centre."""
  rng = np.random.default_rng(seed)
  c = grid.centers().reshape(-1, 3)
  out = np.empty((batch, c.shape[0]), np.float32)
  for b in range(batch):
    k = rng.integers(2, 5)
    centres = np.array([0.0, 0.0, 0.08]) + rng.normal(0.0, [0.03, 0.03, 0.02], size=(k, 3))
    radii = rng.uniform(0.02, 0.07, size=(k, 3))
    q = np.min(np.sum(((c[None] - centres[:, None]) / radii[:, None]) ** 2, axis=-1), axis=0)
    out[b] = 1.0 / (1.0 + np.exp(-6.0 * (1.0 - q)))
  # Empty space exactly empty: values that would underflow to float32 denormals are flushed to
  # zero by XLA but not by PyTorch, which would move arg-max ties and so the gradients apart.
  out[out < 1e-6] = 0.0
  return out.reshape((batch,) + grid.shape)


def make_global_cameras(batch, views, seed):
  """view, projection (B, V, 4, 4) of rig cameras (random azimuth/elevation of the 8 x 4 rig)."""
  import jax
  import jax.numpy as jnp
  from dggn_jax import geometry, rig
  r = rig.DEFAULT_RIG
  rng = np.random.default_rng(seed)
  angles = r.view_angles_deg()
  pick = np.stack([rng.choice(len(angles), views, replace=False) for _ in range(batch)])
  ang = np.radians(angles[pick].reshape(-1, 2))
  dist = rng.uniform(*r.distance_range, size=len(ang))
  targets = np.array([0.0, 0.0, 0.08]) + rng.normal(0.0, r.target_std, size=(len(ang), 3))
  f32 = lambda x: jnp.asarray(x, jnp.float32)
  eyes = jax.vmap(geometry.orbit_eye)(f32(targets), f32(ang[:, 0]), f32(ang[:, 1]), f32(dist))
  cams = jax.vmap(r.camera)(jax.vmap(geometry.look_at)(eyes, f32(targets)))
  shape = (batch, views, 4, 4)
  return (np.asarray(cams.view).reshape(shape), np.asarray(cams.projection).reshape(shape),
          r.height, r.width)


def make_local_cameras(batch, views, seed):
  """view, projection (B, V, 4, 4) of gripper cameras at random grasps around the object."""
  import jax
  import jax.numpy as jnp
  from dggn_jax import geometry, rig
  spec = rig.DEFAULT_GRIPPER_CAMERA
  rng = np.random.default_rng(seed)
  n = batch * views
  pos = np.array([0.0, 0.0, 0.08]) + rng.normal(0.0, 0.03, size=(n, 3))
  approach = rng.normal(size=(n, 3))
  approach[:, 2] = -np.abs(approach[:, 2])  # mostly from above
  approach /= np.linalg.norm(approach, axis=1, keepdims=True)
  f32 = lambda x: jnp.asarray(x, jnp.float32)
  T_world_cam = jax.vmap(geometry.look_at)(f32(pos - 0.1 * approach), f32(pos))
  flip = jnp.diag(jnp.array([1.0, -1.0, -1.0, 1.0], jnp.float32))  # grasp +z = approach
  cams = jax.vmap(spec.camera)(T_world_cam @ flip)
  shape = (batch, views, 4, 4)
  return (np.asarray(cams.view).reshape(shape), np.asarray(cams.projection).reshape(shape),
          spec.height, spec.width)


def rays_of(view, proj, height, width, samples):
  """origin (B,V,3), dirs (B,V,N,3), depths (B,V,D), far (B,V) exactly as projector._rays makes them."""
  import jax
  from dggn_jax import projector, rig
  cfg = projector._Static(rig.DEFAULT_GRID, "xla", samples, "linear", height, width)
  f = jax.jit(jax.vmap(jax.vmap(functools.partial(projector._rays, cfg))))
  return tuple(np.asarray(x) for x in f(view, proj))


# --------------------------------------------------------------------------------------------------
# Timing
# --------------------------------------------------------------------------------------------------


def time_jax(fn, args, warmup, reps, before_lower=contextlib.nullcontext):
  import jax
  t0 = time.perf_counter()
  with before_lower():
    lowered = jax.jit(fn).lower(*args)
  compiled = lowered.compile()
  compile_s = time.perf_counter() - t0
  out = None
  t0 = time.perf_counter()
  for _ in range(warmup):
    out = jax.block_until_ready(compiled(*args))
  first_s = (time.perf_counter() - t0) / max(warmup, 1)
  times = []
  for _ in range(reps):
    t0 = time.perf_counter()
    out = jax.block_until_ready(compiled(*args))
    times.append((time.perf_counter() - t0) * 1e3)
  return {"compile_s": round(compile_s, 3), "warmup_ms_each": round(first_s * 1e3, 3),
          "median_ms": float(np.median(times)), "min_ms": float(np.min(times)),
          "times_ms": [round(t, 4) for t in times]}, out


# --------------------------------------------------------------------------------------------------
# Our projector, batched
# --------------------------------------------------------------------------------------------------


def make_fns(grid, height, width, samples, impl, depth_mode="blend"):
  import jax
  import jax.numpy as jnp
  from dggn_jax import projector
  from dggn_jax.geometry import Camera

  def one(occ, view, proj):
    cam = Camera(view=view, projection=proj, height=height, width=width)
    return projector.project(occ, cam, grid, num_samples=samples, depth_mode=depth_mode, impl=impl)

  batched = jax.vmap(jax.vmap(one, in_axes=(None, 0, 0)))

  def fwd(occ, view, proj):
    out = batched(occ, view, proj)
    return out.depth, out.mask

  def loss(occ, view, proj, wd, wm):
    out = batched(occ, view, proj)
    return jnp.sum(out.depth * wd) + jnp.sum(out.mask * wm)

  return fwd, jax.value_and_grad(loss)


@contextlib.contextmanager
def kernel_variant(width=None, block_rays=None, num_warps=None, corners=None, arith=None,
                   pallas_bwd=False):
  """Trace project(impl="pallas") with another kernel configuration / the Pallas backward."""
  from dggn_jax import projector
  from dggn_jax import projector_pallas as pp
  orig_march, orig_scatter = pp.march, projector._scatter_one_sample
  kw = {}
  if block_rays is not None:
    kw["block_rays"] = block_rays
  if num_warps is not None:
    kw["num_warps"] = num_warps
  if corners is not None:
    kw["corners"] = corners
  if arith is not None:
    kw["arith"] = arith
  pp.march = functools.partial(orig_march, image_width=width, **kw)
  if pallas_bwd:
    projector._scatter_one_sample = pp.scatter_one_sample
  try:
    yield
  finally:
    pp.march, projector._scatter_one_sample = orig_march, orig_scatter


def maxdiff(a, b):
  a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
  return float(np.max(np.abs(a - b)))


def grad_diff(a, b):
  a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
  scale = float(np.max(np.abs(b)))
  d = np.abs(a - b)
  return {"max_abs": float(d.max()), "max_abs_ref": scale,
          "frac_voxels_off_1e-3_of_max": float(np.mean(d > 1e-3 * scale))}


# --------------------------------------------------------------------------------------------------
# PyTorch worker (its own process)
# --------------------------------------------------------------------------------------------------


def torch_worker(workdir: str, warmup: int, reps: int) -> None:
  import torch
  import torch.nn.functional as F
  wd = pathlib.Path(workdir)
  meta = json.loads((wd / "meta.json").read_text())
  dev = torch.device("cuda" if torch.cuda.is_available() else "cpu")
  sync = torch.cuda.synchronize if dev.type == "cuda" else (lambda: None)
  res = {"torch_version": torch.__version__, "torch_device": str(
      torch.cuda.get_device_name(0) if dev.type == "cuda" else platform.processor())}
  lower = torch.tensor(meta["lower"][::-1], dtype=torch.float32, device=dev)  # (z, y, x)
  inv = torch.tensor(meta["inv_size"][::-1], dtype=torch.float32, device=dev)
  R = meta["resolution"]

  def timed(fn, n_warm, n_rep):
    for _ in range(n_warm):
      fn()
    sync()
    ts = []
    for _ in range(n_rep):
      t0 = time.perf_counter()
      fn()
      sync()
      ts.append((time.perf_counter() - t0) * 1e3)
    return {"median_ms": float(np.median(ts)), "min_ms": float(np.min(ts)),
            "times_ms": [round(t, 4) for t in ts]}

  for name in meta["configs"]:
    z = np.load(wd / f"{name}_in.npz")
    t = {k: torch.from_numpy(z[k]).to(dev) for k in z.files}
    occ = t["occ"][:, None].contiguous()  # (B, 1, R, R, R): D = x, H = y, W = z
    origin = t["origin"].flip(-1)  # (B, V, 3) as (z, y, x): grid_sample's (W, H, D) order
    dirs = t["dirs"].flip(-1).contiguous()  # (B, V, N, 3)
    depths, far = t["depths"], t["far"]  # (B, V, D), (B, V)

    def build():
      # Normalised coords g = (2 u + 1) / R - 1 of u = (p - lower) / size - 0.5, p = o + d dir.
      g = dirs[:, :, :, None, :] * depths[:, :, None, :, None]
      g.add_(origin[:, :, None, None, :]).sub_(lower).mul_(inv).sub_(0.5)
      return g.mul_(2.0).add_(1.0).div_(R).sub_(1.0)  # (B, V, N, D, 3)

    def forward(grid, inp, need_hard=True):
      u = F.grid_sample(inp, grid, mode="bilinear", padding_mode="zeros", align_corners=False)[:, 0]
      # max / min through the first arg-max / arg-min (torch.argmax and argmin return the first),
      # so that gradients go to one sample per ray as ours do; amax / amin would split them over
      # ties (e.g. all the zero samples of an empty ray).
      mask = torch.gather(u, -1, u.argmax(-1, keepdim=True))[..., 0]
      d = depths[:, :, None, :]
      hard = None
      if need_hard:
        hit = u > 0.5
        first = hit.to(torch.uint8).argmax(-1)  # first True (argmax returns the first maximum)
        hard = torch.where(hit.any(-1), torch.gather(d.expand_as(u), -1, first[..., None])[..., 0],
                           far[..., None])
      b = u * d + (1.0 - u) * far[..., None, None]
      blend = torch.gather(b, -1, b.argmin(-1, keepdim=True))[..., 0]
      return mask, hard, blend

    sync()
    r = {"grid_build": timed(build, warmup, reps)}
    grid = build()
    with torch.no_grad():
      r["fwd"] = timed(lambda: forward(grid, occ), warmup, reps)
      mask, hard, blend = forward(grid, occ)
    outs = {"mask": mask.cpu().numpy(), "hard": hard.cpu().numpy(), "blend": blend.cpu().numpy()}
    del mask, hard, blend
    occ_g = occ.clone().requires_grad_(True)
    wdt, wmt = t["wd"], t["wm"]

    def fwdbwd():
      occ_g.grad = None
      m, _, b = forward(grid, occ_g, need_hard=False)  # the loss uses mask and blend
      loss = (b * wdt).sum() + (m * wmt).sum()
      loss.backward()
      return loss

    r["fwdbwd"] = timed(fwdbwd, warmup, reps)
    fwdbwd()
    outs["grad"] = occ_g.grad[:, 0].cpu().numpy()
    if dev.type == "cuda":
      r["peak_mem_gib"] = torch.cuda.max_memory_allocated() / 2 ** 30
      torch.cuda.reset_peak_memory_stats()
    np.savez(wd / f"{name}_torch_out.npz", **outs)
    res[name] = r
    del grid, occ_g, t
    if dev.type == "cuda":
      torch.cuda.empty_cache()
    _log(f"[torch] {name}: build {r['grid_build']['median_ms']:.2f} ms, fwd "
         f"{r['fwd']['median_ms']:.2f} ms, fwd+bwd {r['fwdbwd']['median_ms']:.2f} ms")
  (wd / "torch.json").write_text(json.dumps(res))


def run_torch(workdir, warmup, reps, timeout):
  cmd = [sys.executable, os.path.abspath(__file__), "--torch-worker", str(workdir),
         "--warmup", str(warmup), "--reps", str(reps)]
  t0 = time.perf_counter()
  proc = subprocess.run(cmd, timeout=timeout)
  wall = time.perf_counter() - t0
  path = pathlib.Path(workdir) / "torch.json"
  if proc.returncode != 0 or not path.exists():
    return {"error": f"torch worker exited with {proc.returncode}"}
  res = json.loads(path.read_text())
  res["worker_wall_s"] = round(wall, 2)
  return res


def _gpu_variants(name, cfg, outs, result, args, grid, occ, view, proj, wd, wm, H, W, D, B, V,
                  reps, work, torch_res):
  """Kernel sweep, tuned variants and the correctness checks of one view configuration (GPU)."""
  import jax
  from dggn_jax import projector_pallas as pp
  (xd, xm), (xl, xg) = outs["xla"]
  tfile = os.path.join(work, f"{name}_torch_out.npz")
  z = None
  sh = (B, V, -1)
  if torch_res is not None and name in torch_res and os.path.exists(tfile):
    cfg["torch"] = torch_res[name]
    z = np.load(tfile)
    cfg["checks_torch_vs_xla"] = {
        "mask_max_abs": maxdiff(z["mask"], np.asarray(xm).reshape(sh)),
        "depth_blend_max_abs": maxdiff(z["blend"], np.asarray(xd).reshape(sh)),
        "grad": grad_diff(z["grad"], xg),
    }
    _log(f"[{name}] torch vs xla: {json.dumps(cfg['checks_torch_vs_xla'])}")
  # Kernel configuration sweep (forward), on the global view only; reuse the winner for local.
  if name == "global":
    sweep = []
    options = [(128, 4), (256, 4), (256, 8), (512, 8)] if not args.no_sweep else [(256, 4)]
    kernels = [(a, c) for a in pp.ARITHS for c in pp.CORNERS
               if not (a == "fast" and c == "packed_vec")]
    for arith, corners in kernels:
      for tiles in (False, True):
        for block, warps in options:
          fwd, _ = make_fns(grid, H, W, D, "pallas")
          var = functools.partial(kernel_variant, width=W if tiles else None, block_rays=block,
                                  num_warps=warps, corners=corners, arith=arith)
          key = {"arith": arith, "corners": corners, "tiles": tiles, "block_rays": block,
                 "num_warps": warps}
          try:
            t, (sd, sm) = time_jax(fwd, (occ, view, proj), args.warmup, reps, before_lower=var)
          except Exception as e:  # a configuration the Triton lowering rejects: say so, go on
            sweep.append({**key, "error": f"{type(e).__name__}: {str(e)[:300]}"})
            _log(f"[sweep] {key}: failed ({type(e).__name__})")
            continue
          t["depth_blend_max_abs_vs_xla"] = maxdiff(sd, xd)
          t["mask_max_abs_vs_xla"] = maxdiff(sm, xm)
          sweep.append({**key, **t})
          _log(f"[sweep] {key}: {t['median_ms']:.3f} ms")
    result["sweep_global_fwd"] = sweep
    best = min((s for s in sweep if "error" not in s), key=lambda s: s["median_ms"])
    result["best_kernel_config"] = {k: best[k] for k in ("arith", "corners", "tiles", "block_rays",
                                                          "num_warps")}
  bc = result["best_kernel_config"]
  for label, pbwd in (("pallas_tuned", False), ("pallas_tuned_pbwd", True)):
    fwd, fwdbwd = make_fns(grid, H, W, D, "pallas")
    var = functools.partial(kernel_variant, width=W if bc["tiles"] else None,
                            block_rays=bc["block_rays"], num_warps=bc["num_warps"],
                            corners=bc.get("corners"), arith=bc.get("arith"), pallas_bwd=pbwd)
    entry = {}
    if not pbwd:
      entry["fwd"], _ = time_jax(fwd, (occ, view, proj), args.warmup, reps, before_lower=var)
    entry["fwdbwd"], b_out = time_jax(fwdbwd, (occ, view, proj, wd, wm), args.warmup, reps,
                                      before_lower=var)
    outs[label] = (None, b_out)
    cfg[label] = entry
    _log(f"[{name}] {label}: " + ", ".join(f"{k} {v['median_ms']:.3f} ms" for k, v in entry.items()))

  # Checks: pallas vs xla (values and gradients), hard depth for the torch comparison.
  (pd, pm), _ = outs["pallas"]
  checks = {"pallas_vs_xla": {"depth_blend_max_abs": maxdiff(pd, xd), "mask_max_abs": maxdiff(pm, xm)}}
  for label in ("pallas", "pallas_tuned", "pallas_tuned_pbwd"):
    checks["pallas_vs_xla"][f"grad_{label}"] = grad_diff(outs[label][1][1], xg)
  cfg["checks"] = checks
  if z is not None:
    hard_fwd, _ = make_fns(grid, H, W, D, "pallas", depth_mode="hard")
    ph, _ = jax.jit(hard_fwd)(occ, view, proj)
    ph_np = np.asarray(ph).reshape(sh)
    checks["torch_vs_pallas"] = {
        "mask_max_abs": maxdiff(z["mask"], np.asarray(pm).reshape(sh)),
        "depth_blend_max_abs": maxdiff(z["blend"], np.asarray(pd).reshape(sh)),
        "depth_hard_max_abs": maxdiff(z["hard"], ph_np),
        "depth_hard_frac_pixels_differ": float(np.mean(z["hard"] != ph_np)),
        "grad_vs_pallas_tuned_pbwd": grad_diff(z["grad"], outs["pallas_tuned_pbwd"][1][1]),
    }
    _log(f"[{name}] torch vs pallas: {json.dumps(checks['torch_vs_pallas'])}")
  _log(f"[{name}] pallas vs xla: {json.dumps(checks['pallas_vs_xla'])}")


# --------------------------------------------------------------------------------------------------
# Main
# --------------------------------------------------------------------------------------------------


def _write(result, path):
  os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
  tmp = path + ".tmp"
  with open(tmp, "w") as f:
    json.dump(result, f, indent=1)
  os.replace(tmp, path)


def main(argv=None):
  ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
  ap.add_argument("--mode", choices=("gpu", "cpu"), default="gpu")
  ap.add_argument("--out", default=None, help="JSON path (default benchmarks/results/projector_<mode>.json)")
  ap.add_argument("--batch", type=int, default=None)
  ap.add_argument("--views", type=int, default=4)
  ap.add_argument("--samples", type=int, default=64)
  ap.add_argument("--warmup", type=int, default=2)
  ap.add_argument("--reps", type=int, default=None)
  ap.add_argument("--no-torch", action="store_true")
  ap.add_argument("--no-sweep", action="store_true")
  ap.add_argument("--torch-worker", default=None, help=argparse.SUPPRESS)
  args = ap.parse_args(argv)
  if args.torch_worker:
    torch_worker(args.torch_worker, args.warmup, args.reps or 5)
    return

  import jax
  import jax.numpy as jnp
  import jaxlib
  from dggn_jax import rig
  from dggn_jax import projector_pallas as pp
  from dggn_jax.versions import host_line

  gpu = args.mode == "gpu"
  out = args.out or os.path.join(os.path.dirname(os.path.abspath(__file__)), "results",
                                 f"projector_{args.mode}.json")
  if gpu and jax.default_backend() != "gpu" and not os.environ.get("BENCH_PROJECTOR_DRY_RUN"):
    raise SystemExit(f"--mode gpu needs a GPU backend, JAX has {jax.default_backend()!r}")
  B = args.batch or (256 if gpu else 2)
  V, D = args.views, args.samples
  reps = args.reps or (20 if gpu else 3)
  xla_reps = max(3, reps // 4) if gpu else reps
  grid = rig.DEFAULT_GRID
  dev = jax.devices()[0]
  result = {
      "benchmark": "projector", "mode": args.mode, "device": dev.device_kind,
      "platform": dev.platform, "jax_version": jax.__version__,
      "jaxlib_version": jaxlib.__version__, "python": platform.python_version(), "cpu": host_line(),
      "batch": B, "views": V, "samples": D, "grid_resolution": grid.resolution,
      "warmup": args.warmup, "reps": reps, "xla_reps": xla_reps, "floor_note": FLOOR_NOTE,
      "targets": TARGETS, "configs": {},
  }
  _log(f"device {dev.device_kind}, jax {jax.__version__}, B={B} V={V} D={D}")

  # Scenes and rays (the rays also go to the torch worker).
  t0 = time.perf_counter()
  occ_np = make_occupancy(grid, B, seed=0)
  cams = {"global": make_global_cameras(B, V, seed=1), "local": make_local_cameras(B, V, seed=2)}
  rng = np.random.default_rng(3)
  work = tempfile.mkdtemp(prefix="bench_projector_")
  data = {}
  for name, (view, proj, H, W) in cams.items():
    origin, dirs, depths, far = rays_of(view, proj, H, W, D)
    wd = rng.normal(size=(B, V, H, W)).astype(np.float32)
    wm = rng.normal(size=(B, V, H, W)).astype(np.float32)
    data[name] = dict(view=view, proj=proj, H=H, W=W, wd=wd, wm=wm)
    np.savez(os.path.join(work, f"{name}_in.npz"), occ=occ_np, origin=origin, dirs=dirs,
             depths=depths, far=far, wd=wd.reshape(B, V, -1), wm=wm.reshape(B, V, -1))
  geo = pp._geo(grid)
  pathlib.Path(work, "meta.json").write_text(json.dumps(
      {"configs": list(cams), "lower": list(geo.lower), "inv_size": list(geo.inv_size),
       "resolution": grid.resolution}))
  _log(f"scene + rays: {time.perf_counter() - t0:.1f} s")

  torch_res = None
  if not args.no_torch:
    try:
      import importlib.util
      have_torch = importlib.util.find_spec("torch") is not None
    except Exception:  # noqa: BLE001
      have_torch = False
    if have_torch:
      _log("torch worker ...")
      torch_res = run_torch(work, args.warmup, 5 if gpu else reps, timeout=300)
    else:
      torch_res = {"error": "torch is not installed"}
    result["torch"] = {k: v for k, v in torch_res.items() if k in (
        "torch_version", "torch_device", "worker_wall_s", "error")}

  occ = jnp.asarray(occ_np)
  impls = ("xla", "pallas") if gpu else ("xla",)
  for name, dd in data.items():
    H, W = dd["H"], dd["W"]
    samples = B * V * H * W * D
    view, proj = jnp.asarray(dd["view"]), jnp.asarray(dd["proj"])
    wd, wm = jnp.asarray(dd["wd"]), jnp.asarray(dd["wm"])
    cfg = {"height": H, "width": W, "trilinear_samples": samples}
    outs = {}
    result["configs"][name] = cfg
    for impl in impls:
      fwd, fwdbwd = make_fns(grid, H, W, D, impl)
      n = xla_reps if impl == "xla" else reps
      try:
        f_t, f_out = time_jax(fwd, (occ, view, proj), args.warmup, n)
        b_t, b_out = time_jax(fwdbwd, (occ, view, proj, wd, wm), args.warmup, n)
      except Exception as e:  # noqa: BLE001 - keep what was measured, say what broke
        import traceback
        traceback.print_exc()
        cfg[impl] = {"error": f"{type(e).__name__}: {e}"[:2000]}
        continue
      cfg[impl] = {"fwd": f_t, "fwdbwd": b_t}
      outs[impl] = (f_out, b_out)
      _log(f"[{name}] {impl}: fwd {f_t['median_ms']:.3f} ms (compile {f_t['compile_s']:.1f} s), "
           f"fwd+bwd {b_t['median_ms']:.3f} ms (compile {b_t['compile_s']:.1f} s)")
      _write(result, out)

    if gpu:
      try:
        _gpu_variants(name, cfg, outs, result, args, grid, occ, view, proj, wd, wm, H, W, D, B, V,
                      reps, work, torch_res)
      except Exception as e:  # noqa: BLE001 - keep what was measured, say what broke
        import traceback
        traceback.print_exc()
        cfg["error"] = f"{type(e).__name__}: {e}"[:2000]
      _write(result, out)
    if not gpu:
      x = cfg["xla"]
      cfg["ratios"] = {"xla_fwdbwd_over_fwd": x["fwdbwd"]["median_ms"] / x["fwd"]["median_ms"],
                       "xla_fwd_ns_per_sample": x["fwd"]["median_ms"] * 1e6 / samples}
      if torch_res is not None and name in torch_res:
        t = torch_res[name]
        cfg["torch"] = t
        cfg["ratios"]["torch_fwd_over_xla_fwd"] = t["fwd"]["median_ms"] / x["fwd"]["median_ms"]
        cfg["ratios"]["torch_fwdbwd_over_xla_fwdbwd"] = (t["fwdbwd"]["median_ms"] /
                                                         x["fwdbwd"]["median_ms"])

  if gpu:
    try:
      _summary(result)
    except Exception as e:  # noqa: BLE001
      result["summary"] = {"error": f"{type(e).__name__}: {e}"}
  _write(result, out)
  _log(f"wrote {out}")


def _summary(result):
  """Fastest Pallas variant of the global view against the targets and PyTorch."""
  g = result["configs"]["global"]
  fastest = lambda key: min((g[k][key]["median_ms"], k) for k in g
                            if isinstance(g.get(k), dict) and key in g[k] and k.startswith("pallas"))
  ff, fk = fastest("fwd")
  bf, bk = fastest("fwdbwd")
  summary = {"global_fwd_ms": ff, "global_fwd_variant": fk, "global_fwdbwd_ms": bf,
             "global_fwdbwd_variant": bk,
             "fwd_target_met": ff <= TARGETS["global_fwd_ms"],
             "fwdbwd_target_met": bf <= TARGETS["global_fwdbwd_ms"]}
  if "torch" in g:
    summary["torch_fwd_ms"] = g["torch"]["fwd"]["median_ms"]
    summary["torch_grid_build_ms"] = g["torch"]["grid_build"]["median_ms"]
    summary["torch_fwdbwd_ms"] = g["torch"]["fwdbwd"]["median_ms"]
    summary["faster_than_torch_fwd"] = ff < summary["torch_fwd_ms"]
    summary["faster_than_torch_fwdbwd"] = bf < summary["torch_fwdbwd_ms"]
  result["summary"] = summary
  _log("summary " + json.dumps(summary))


if __name__ == "__main__":
  main()
