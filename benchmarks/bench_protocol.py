"""Shorter trial phases vs the labels they change (C MuJoCo, CPU): is a shorter trial the same label?

An MJX trial's cost is proportional to its physics steps (close + lift + hold = 375 at 2 ms).
Per category's first vr101 object: antipodal seeds, then grasps at 1 cm / 5 deg and 2 cm / 10 deg
of them (where both outcomes occur; at the appendix's 5 cm / 20 deg ~98 % fail, which would make
any variant 'agree'). Each variant's labels are compared with the labelling preset's.

    python benchmarks/bench_protocol.py --per-object 100 --out benchmarks/results/protocol_cpu.json
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
import tempfile
from pathlib import Path

import numpy as np

VARIANTS = {  # (close, lift, hold) seconds
    "label (0.25, 0.40, 0.10)": (0.25, 0.40, 0.10),
    "(0.20, 0.30, 0.05)": (0.20, 0.30, 0.05),
    "(0.15, 0.25, 0.05)": (0.15, 0.25, 0.05),
    "(0.10, 0.20, 0.05)": (0.10, 0.20, 0.05),
}
PRESET = next(iter(VARIANTS))  # the labelling preset: every variant is compared with it


def main(argv=None) -> int:
  p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
  p.add_argument("--per-object", type=int, default=100, help="grasps per object (half at each noise)")
  p.add_argument("--processes", type=int, default=0, help="C MuJoCo processes (0 = all cores)")
  p.add_argument("--out", type=Path)
  args = p.parse_args(argv)
  from dggn_jax.objects.sets import CATEGORIES, generate_standard_set
  from dggn_jax.scene import ObjectPose
  from dggn_jax.sim.model import build_trial_model
  from dggn_jax.sim.reference import run_reference
  from dggn_jax.sim.seeds import antipodal_seeds, perturb
  from dggn_jax.sim.settings import LABEL_SETTINGS
  objs = generate_standard_set("vr101", Path(tempfile.mkdtemp()) / "objects")
  pose = ObjectPose((0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0))
  base = dataclasses.replace(LABEL_SETTINGS, piece_bins=(13, 19, 25, 33))
  labels: dict = {v: [] for v in VARIANTS}
  used = []
  for cat in CATEGORIES:
    name = next(n for n in objs.names() if n.startswith(cat + "_"))
    asset = objs.asset(name)
    rng = np.random.default_rng(0)
    tm0 = build_trial_model(asset, pose, settings=base)
    seeds = antipodal_seeds(tm0, asset, 10, rng)
    if len(seeds) == 0:
      print(f"{name}: no seeds, skipped", flush=True)
      continue
    half = args.per_object // 2
    a1, _ = perturb(seeds, half // len(seeds) + 1, rng, pos_std=0.01, rot_std=math.radians(5))
    a2, _ = perturb(seeds, half // len(seeds) + 1, rng, pos_std=0.02, rot_std=math.radians(10))
    acts = np.concatenate([a1[:half], a2[:half]])
    used.append(name)
    for v, (close, lift, hold) in VARIANTS.items():
      tm = build_trial_model(asset, pose, settings=base.replace(close_time=close, lift_time=lift, hold_time=hold))
      res = run_reference(tm, acts, processes=args.processes or None)  # (timing: pool start-up dominates)
      labels[v].append(res["success"])
    print(f"{name}: {len(acts)} grasps, success {np.mean(labels[PRESET][-1]):.2f}", flush=True)
  ref = np.concatenate(labels[PRESET])
  rows = []
  for v, (close, lift, hold) in VARIANTS.items():
    got = np.concatenate(labels[v])
    per = {n: float(np.mean(a == b)) for n, a, b in zip(used, labels[v], labels[PRESET])}
    steps = int(round((close + lift + hold) / base.timestep))
    rows.append({"variant": v, "steps": steps, "agreement": float(np.mean(got == ref)),
                 "success_rate": float(np.mean(got)), "per_object": per})
    print(json.dumps(rows[-1]), flush=True)
  if args.out:
    from dggn_jax.io import atomic_write_json
    atomic_write_json(args.out, {"grasps": int(len(ref)), "objects": used, "timestep": base.timestep,
                                 "results": rows})
  return 0


if __name__ == "__main__":
  sys.exit(main())
