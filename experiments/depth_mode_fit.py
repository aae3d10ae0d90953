"""Which differentiable depth trains better? Fit a free 32^3 grid to multi-view depth + silhouettes.

    python experiments/depth_mode_fit.py [--steps 300] [--out experiments/results/depth_modes.json]

No network: the occupancy logits themselves are optimised (Adam) against the paper's shape loss
(lambda_D = 0.5 on foreground L1 depth, lambda_M = 10 on L2 silhouette) of 4 random views per step
out of 16 rig views of an analytic target (mug, sphere, box). This isolates the projector's
gradient: ``hard`` learns from the silhouette alone (its depth has no gradient, as in the paper),
``blend`` and ``expected`` also from depth. Reported: IoU of (occupancy > 0.5) with the target and
the depth error on held-out views. About a minute per mode and shape on a 2-core CPU.
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import optax

from dggn_jax import projector, rig
from dggn_jax.demo import analytic_occupancy
from dggn_jax.versions import host_line


def fit(shape: str, mode: str, steps: int, size: int, seed: int = 0) -> dict:
  grid = rig.DEFAULT_GRID
  cam_rig = rig.CameraRig(height=size, width=size)
  target = jnp.asarray(analytic_occupancy(shape, grid))
  cams, _ = cam_rig.sample_cameras(np.random.default_rng(seed), np.array([0.0, 0.0, 0.06]))
  train_idx, test_idx = np.arange(0, 32, 2), np.arange(1, 32, 2)  # held-out views interleave
  proj_hard = jax.vmap(lambda o, c: projector.project(o, c, grid, depth_mode="hard"), (None, 0))
  gt = jax.jit(proj_hard)(target, cams)

  def loss_fn(logits, idx):
    occ = jax.nn.sigmoid(logits)
    c = jax.tree.map(lambda a: a[idx], cams)
    out = jax.vmap(lambda cc: projector.project(occ, cc, grid, depth_mode=mode))(c)
    fg = gt.mask[idx] > 0.5
    l_depth = jnp.sum(jnp.abs(out.depth - gt.depth[idx]) * fg) / jnp.maximum(fg.sum(), 1)
    l_mask = jnp.mean((out.mask - gt.mask[idx]) ** 2)
    return 0.5 * l_depth + 10.0 * l_mask

  opt = optax.adam(0.1)
  logits = jnp.full(grid.shape, -2.0)
  state = opt.init(logits)

  @jax.jit
  def step(logits, state, key):
    idx = jax.random.choice(key, jnp.asarray(train_idx), (4,), replace=False)
    loss, g = jax.value_and_grad(loss_fn)(logits, idx)
    upd, state = opt.update(g, state)
    return optax.apply_updates(logits, upd), state, loss

  key = jax.random.PRNGKey(seed)
  t0 = time.perf_counter()
  for i in range(steps):
    logits, state, loss = step(logits, state, jax.random.fold_in(key, i))
  loss = float(loss)
  seconds = time.perf_counter() - t0
  occ = jax.nn.sigmoid(logits) > 0.5
  tgt = target > 0.5
  iou = float((occ & tgt).sum() / jnp.maximum((occ | tgt).sum(), 1))
  pred = jax.jit(proj_hard)(occ.astype(jnp.float32), cams)
  both = (pred.mask[test_idx] > 0.5) & (gt.mask[test_idx] > 0.5)
  depth_err = float(jnp.sum(jnp.abs(pred.depth[test_idx] - gt.depth[test_idx]) * both) / both.sum())
  mask_iou = float(((pred.mask[test_idx] > 0.5) & (gt.mask[test_idx] > 0.5)).sum()
                   / ((pred.mask[test_idx] > 0.5) | (gt.mask[test_idx] > 0.5)).sum())
  return {"shape": shape, "depth_mode": mode, "steps": steps, "image_size": size,
          "final_loss": loss, "voxel_iou": iou, "heldout_depth_l1_m": depth_err,
          "heldout_mask_iou": mask_iou, "seconds": seconds}


def main() -> None:
  ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
  ap.add_argument("--steps", type=int, default=300)
  ap.add_argument("--size", type=int, default=64, help="image size of the views (paper: 128)")
  ap.add_argument("--shapes", nargs="+", default=["mug", "sphere", "box"])
  ap.add_argument("--modes", nargs="+", default=["hard", "blend", "expected"])
  ap.add_argument("--out", type=Path, default=Path("experiments/results/depth_modes.json"))
  args = ap.parse_args()
  rows = []
  for shape in args.shapes:
    for mode in args.modes:
      r = fit(shape, mode, args.steps, args.size)
      rows.append(r)
      print(f"{shape:7s} {mode:9s} voxel IoU {r['voxel_iou']:.3f}  held-out depth L1 "
            f"{1e3 * r['heldout_depth_l1_m']:.1f} mm  mask IoU {r['heldout_mask_iou']:.3f}  "
            f"({r['seconds']:.0f} s)", flush=True)
  args.out.parent.mkdir(parents=True, exist_ok=True)
  args.out.write_text(json.dumps({"backend": jax.default_backend(), "machine": platform.processor(), "cpu": host_line(),
                                  "jax": jax.__version__, "results": rows}, indent=2) + "\n")
  print(f"wrote {args.out}")


if __name__ == "__main__":
  main()
