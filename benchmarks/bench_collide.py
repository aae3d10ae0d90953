"""Merged vs MJX's own collision calls (dggn_jax.sim.collide): compile time, grasps/s, labels.

For one vr101 object (default: the first cup, 13 convex pieces), builds the label trial, and for
each variant (``unmerged``: MJX's driver, one call per piece and function; ``merged``: pieces of
equal rounded hull shapes in one call; ``capN``: merged, and box-mesh pairs cut to the N nearest
by bounding spheres) labels one batch of perturbed seed grasps twice: the first call compiles,
the second is the steady rate. Labels are compared with the first variant's.

    python benchmarks/bench_collide.py --object cup_000 --batch 4096 --variants unmerged merged cap16
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
import tempfile
import time
from pathlib import Path

import jax
import numpy as np


def main(argv=None) -> int:
  p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
  p.add_argument("--object", default="cup_000", help="vr101 object name")
  p.add_argument("--batch", type=int, default=4096)
  p.add_argument("--variants", nargs="+", default=["unmerged", "merged"])
  p.add_argument("--piece-bins", type=int, nargs="*", default=[13, 19, 25, 33])
  p.add_argument("--out", type=Path, help="JSON file for the figures")
  args = p.parse_args(argv)
  from dggn_jax.objects.sets import generate_standard_set
  from dggn_jax.scene import ObjectPose
  from dggn_jax.sim.label import BatchLabeller
  from dggn_jax.sim.model import build_trial_model
  from dggn_jax.sim.seeds import antipodal_seeds, perturb
  from dggn_jax.sim.settings import LABEL_SETTINGS
  from dggn_jax.sim.trial import make_mjx_trial
  objs = generate_standard_set("vr101", Path(tempfile.mkdtemp()) / "objects")
  asset = objs.asset(args.object)
  pose = ObjectPose((0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0))
  rng = np.random.default_rng(0)
  results, base = [], None
  print(f"{jax.devices()[0].device_kind}: {args.object} ({len(asset.pieces)} pieces), batch {args.batch}",
        flush=True)
  for v in args.variants:
    cap = int(v[3:]) if v.startswith("cap") else -1
    settings = dataclasses.replace(LABEL_SETTINGS, max_geom_pairs=cap, piece_bins=tuple(args.piece_bins))
    tm = build_trial_model(asset, pose, settings=settings)
    if base is None:
      seeds = antipodal_seeds(tm, asset, 10, rng)
      acts, _ = perturb(seeds, args.batch // len(seeds) + 1, rng, pos_std=0.01, rot_std=math.radians(5))
      acts = acts[:args.batch].astype(np.float32)
    lab = BatchLabeller(make_mjx_trial(tm, merged=v != "unmerged"), args.batch)
    t = time.perf_counter()
    first = lab(acts)
    t_first = time.perf_counter() - t
    t = time.perf_counter()
    out = lab(acts)
    t_steady = time.perf_counter() - t
    if base is None:
      base = out
    row = {"variant": v, "first_call_s": round(t_first, 2), "steady_s": round(t_steady, 3),
           "grasps_per_s": round(args.batch / t_steady, 1),
           "agreement": {k: float(np.mean(out[k] == base[k])) for k in ("success", "in_collision", "held")},
           "success_rate": float(np.mean(out["success"])), "repeatable": bool(np.array_equal(first["success"], out["success"]))}
    results.append(row)
    print(json.dumps(row), flush=True)
  report = {"device": jax.devices()[0].device_kind, "object": args.object, "pieces": len(asset.pieces),
            "piece_bins": args.piece_bins, "batch": args.batch, "results": results}
  if args.out:
    from dggn_jax.io import atomic_write_json
    atomic_write_json(args.out, report)
  return 0


if __name__ == "__main__":
  sys.exit(main())
