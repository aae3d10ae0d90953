"""The C MuJoCo labeller alone (``--backend mujoco``): grasps per second on one core and on all cores.

The speed peer of ``bench_label.py`` without its MJX half, so that it runs in seconds on any
machine. Per object (one per category, ``generate_set(per_category=1, seed=0)``): antipodal seeds
(16, found at the reference settings as in ``bench_label.py``), the appendix's perturbations
(5 cm / 20 deg), ``--grasps`` trials per core at the labelling settings (``LABEL_SETTINGS``: early
exit per grasp), timed on a ``ReferencePool`` that is already up (its start-up apart) and, for the
one-core figure, serially in this process. Reported per object: both rates, the share that starts
in collision (decided by one ``mj_forward``), the success rate.

  python benchmarks/bench_c_labeller.py --out benchmarks/results/c_labeller_cpu.json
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
  ap.add_argument("--grasps", type=int, default=400, help="timed grasps per core and object")
  ap.add_argument("--serial-grasps", type=int, default=200, help="grasps timed on one core per object")
  ap.add_argument("--processes", type=int, default=0, help="worker processes (default: all cores)")
  ap.add_argument("--seed", type=int, default=0)
  ap.add_argument("--out", default="benchmarks/results/c_labeller_cpu.json")
  args = ap.parse_args(argv)
  if min(args.grasps, args.serial_grasps) < 1:
    ap.error("--grasps and --serial-grasps must be >= 1")

  import mujoco
  from dggn_jax.objects.sets import generate_set
  from dggn_jax.scene import ObjectPose
  from dggn_jax.sim.model import build_trial_model
  from dggn_jax.sim.reference import ReferencePool, reference_trials
  from dggn_jax.sim.seeds import antipodal_seeds, perturb
  from dggn_jax.sim.settings import LABEL_SETTINGS, REFERENCE_SETTINGS

  procs = args.processes or os.cpu_count() or 1
  pose = ObjectPose((0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0))
  objset = generate_set(tempfile.mkdtemp(prefix="bench_c_labeller_"), 1, args.seed)
  work = []
  for name in objset.names():
    asset, rng = objset.asset(name), np.random.default_rng(args.seed)
    seeds = antipodal_seeds(build_trial_model(asset, pose, settings=REFERENCE_SETTINGS), asset, 16, rng)
    if not len(seeds):
      print(f"{name}: no seed grasps; skipped", flush=True)
      continue
    n = args.grasps * procs
    actions, _ = perturb(seeds, math.ceil(n / len(seeds)), rng)
    work.append((name, asset, build_trial_model(asset, pose, settings=LABEL_SETTINGS),
                 rng.permutation(actions)[:n].astype(np.float32)))
  rows = []
  with ReferencePool([w[2] for w in work], procs) as pool:
    for i, (name, asset, tm, actions) in enumerate(work):
      t0 = time.perf_counter()
      res = pool(actions, i)
      pool_s = time.perf_counter() - t0
      serial = actions[:args.serial_grasps]
      t0 = time.perf_counter()
      one = reference_trials(tm, serial)
      serial_s = time.perf_counter() - t0
      for k in one:  # the pool and this process run the same trials
        if not np.array_equal(one[k], res[k][:len(serial)]):
          raise AssertionError(f"{name}: pool and serial labels differ in {k}")
      row = {"object": name, "category": objset.entry(name).category, "pieces": len(asset.pieces),
             "grasps": len(actions), "all_cores_grasps_per_s": len(actions) / pool_s,
             "one_core_grasps_per_s": len(serial) / serial_s,
             "in_collision_rate": float(res["in_collision"].mean()),
             "success_rate": float(res["success"].mean())}
      rows.append(row)
      print(f"{name}: {row['all_cores_grasps_per_s']:.0f} grasps/s on {procs} processes, "
            f"{row['one_core_grasps_per_s']:.0f} on one core; {row['in_collision_rate']:.0%} start "
            f"in collision, {row['success_rate']:.1%} succeed", flush=True)
    startup = pool.startup_s
  total = sum(r["grasps"] for r in rows) / sum(r["grasps"] / r["all_cores_grasps_per_s"] for r in rows)
  from dggn_jax.versions import host_line
  out = {"cpu_cores": os.cpu_count(), "processes": procs, "host": platform.node(), "cpu": host_line(),
         "mujoco": mujoco.__version__, "objects": f"generate_set(per_category=1, seed={args.seed})",
         "perturbation": "appendix (5 cm, 20 deg)", "settings": LABEL_SETTINGS.to_dict(),
         "pool_startup_s": startup, "all_cores_grasps_per_s_overall": total, "rows": rows}
  Path(args.out).parent.mkdir(parents=True, exist_ok=True)
  Path(args.out).write_text(json.dumps(out, indent=1) + "\n")
  print(f"overall {total:.0f} grasps/s on {procs} processes -> {args.out}")
  return 0


if __name__ == "__main__":
  raise SystemExit(main())
