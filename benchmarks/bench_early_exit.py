"""What ``TrialSettings.early_exit`` saves and whether it changes a label, in C MuJoCo (CPU).

Per object of a generated set (``--per-category`` objects of every category): seeds, then grasps
half near the seeds (1 cm / 5 deg) and half with the appendix's noise (5 cm / 20 deg); each grasp
runs the full trial and the early-exit trial at the same settings (default ``LABEL_SETTINGS``).
Reported per object and overall: label agreement (the early exit may only differ where a grasp
whose pads did not both touch the object after closing would still have been held after the lift),
the share of grasps stopped at placement (in collision) and after closing (pads not both on the
object), simulated steps per grasp, and the C speed-up on all cores. The MJX side of the same
setting is timed by ``bench_label.py --extra '{"early_exit": true}' --grasps N``.

  python benchmarks/bench_early_exit.py --grasps 400 --out benchmarks/results/early_exit_cpu.json
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import tempfile
import time
from pathlib import Path

import numpy as np


def main(argv=None) -> int:
  ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
  ap.add_argument("--grasps", type=int, default=400, help="grasps per object (half near, half far)")
  ap.add_argument("--per-category", type=int, default=1, help="objects per category")
  ap.add_argument("--seed", type=int, default=0)
  ap.add_argument("--processes", type=int, default=0, help="C processes (default: all cores)")
  ap.add_argument("--out", default="benchmarks/results/early_exit_cpu.json")
  args = ap.parse_args(argv)

  from dggn_jax.objects.sets import generate_set
  from dggn_jax.scene import ObjectPose
  from dggn_jax.sim.model import build_trial_model
  from dggn_jax.sim.reference import run_reference
  from dggn_jax.sim.seeds import antipodal_seeds, perturb
  from dggn_jax.sim.settings import LABEL_SETTINGS

  procs = args.processes or os.cpu_count() or 1
  pose = ObjectPose((0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0))
  objset = generate_set(tempfile.mkdtemp(prefix="bench_early_exit_"), args.per_category, args.seed)
  full_s, exit_s = LABEL_SETTINGS.replace(early_exit=False), LABEL_SETTINGS.replace(early_exit=True)
  rows, totals = [], {"grasps": 0, "agree": 0, "full_s": 0.0, "exit_s": 0.0, "steps_full": 0,
                      "steps_exit": 0, "in_collision": 0, "not_engaged": 0}
  for name in objset.names():
    asset = objset.asset(name)
    rng = np.random.default_rng(args.seed)
    tm_full = build_trial_model(asset, pose, settings=full_s)
    tm_exit = build_trial_model(asset, pose, settings=exit_s)
    seeds = antipodal_seeds(tm_full, asset, 16, rng)
    if not len(seeds):
      print(f"{name}: no seed grasps; skipped", flush=True)
      continue
    half = args.grasps // 2
    near, _ = perturb(seeds, math.ceil(half / len(seeds)), rng, pos_std=0.01, rot_std=math.radians(5))
    far, _ = perturb(seeds, math.ceil(half / len(seeds)), rng)
    acts = np.concatenate([near[:half], far[:half]]).astype(np.float32)
    t0 = time.perf_counter()
    full = run_reference(tm_full, acts, processes=procs)
    t_full = time.perf_counter() - t0
    t0 = time.perf_counter()
    cut = run_reference(tm_exit, acts, processes=procs)
    t_exit = time.perf_counter() - t0
    agree = full["success"] == cut["success"]
    coll = cut["in_collision"] | ~np.isfinite(acts).all(axis=1)
    # lifted: a rise or a hold was measured (a trial stopped after closing reports neither; one
    # that went invalid counts as stopped, which undercounts its steps - rare)
    lifted = ~coll & ((cut["object_rise"] != 0) | cut["held"])
    not_engaged = ~coll & ~lifted
    s = full_s
    steps_exit = int((~coll).sum() * s.close_steps + lifted.sum() * (s.lift_steps + s.hold_steps))
    row = {"object": name, "category": objset.entry(name).category, "pieces": len(asset.pieces),
           "grasps": len(acts), "agreement": float(agree.mean()),
           "disagreements": int((~agree).sum()),
           "success_rate_full": float(full["success"].mean()),
           "stopped_in_collision": float(coll.mean()), "stopped_after_close": float(not_engaged.mean()),
           "lifted": float(lifted.mean()),
           "steps_per_grasp_full": s.total_steps, "steps_per_grasp_exit": steps_exit / len(acts),
           "c_full_grasps_per_s": len(acts) / t_full, "c_exit_grasps_per_s": len(acts) / t_exit}
    rows.append(row)
    print(json.dumps(row), flush=True)
    totals["grasps"] += len(acts)
    totals["agree"] += int(agree.sum())
    totals["full_s"] += t_full
    totals["exit_s"] += t_exit
    totals["steps_full"] += s.total_steps * len(acts)
    totals["steps_exit"] += steps_exit
    totals["in_collision"] += int(coll.sum())
    totals["not_engaged"] += int(not_engaged.sum())
  n = max(totals["grasps"], 1)
  from dggn_jax.versions import host_line
  summary = {
      "benchmark": "early_exit", "host": platform.node(), "cpu": host_line(), "cpu_cores": os.cpu_count(),
      "processes": procs, "settings": LABEL_SETTINGS.to_dict(), "grasps": totals["grasps"],
      "agreement": totals["agree"] / n, "disagreements": totals["grasps"] - totals["agree"],
      "stopped_in_collision": totals["in_collision"] / n,
      "stopped_after_close": totals["not_engaged"] / n,
      "steps_ratio_full_over_exit": totals["steps_full"] / max(totals["steps_exit"], 1),
      "c_speedup": totals["full_s"] / max(totals["exit_s"], 1e-9), "rows": rows}
  print(json.dumps({k: v for k, v in summary.items() if k != "rows"}, indent=1), flush=True)
  out = Path(args.out)
  out.parent.mkdir(parents=True, exist_ok=True)
  out.write_text(json.dumps(summary, indent=1) + "\n")
  return 0


if __name__ == "__main__":
  raise SystemExit(main())
