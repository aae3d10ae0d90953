"""The labelling *job* end to end: a generated set's scenes -> seeds -> multi-scene MJX -> shards.

``bench_label.py`` times one object's trials at a fixed batch; this times what the pipeline's
label stage does on a whole set: seed sampling on a CPU process pool, structure groups (one
compiled program each), and full batches packed with grasps of many scenes. Reports the
preparation seconds, per group the compile-bearing first call and the total, and grasps/s with
and without compilation.

  python benchmarks/bench_label_job.py --set vr101 --scenes-per-object 1 --out $OUT/label_job.json
  python benchmarks/bench_label_job.py --set vr101 --per-category 1 --num-seeds 2 --per-seed 4 --batch 256   # CPU smoke
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import signal
import tempfile
import time
from pathlib import Path


def _interrupt(signum, frame):
  raise KeyboardInterrupt


def main() -> int:
  ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
  ap.add_argument("--set", default="vr101", help="standard object set (dggn objects --help)")
  ap.add_argument("--per-category", type=int, default=None,
                  help="use only the first N objects of each category (default: all)")
  ap.add_argument("--scenes-per-object", type=int, default=1)
  ap.add_argument("--num-seeds", type=int, default=10)
  ap.add_argument("--per-seed", type=int, default=100)
  ap.add_argument("--batch", type=int, default=8192, help="grasps per device call")
  ap.add_argument("--piece-bins", type=int, nargs="*", default=[13, 19, 25, 33],
                  help="TrialSettings.piece_bins (the paper recipe's); give none to turn off")
  ap.add_argument("--out", default=None, help="JSON path (default: print only)")
  args = ap.parse_args()

  import jax
  from dggn_jax.objects.sets import generate_standard_set
  from dggn_jax.scenes import sample_scenes
  from dggn_jax.sim.label import LabelJob, label_scenes
  from dggn_jax.sim.settings import LABEL_SETTINGS

  tmp = Path(tempfile.mkdtemp(prefix="bench_label_job_"))
  t = time.perf_counter()
  objset = generate_standard_set(args.set, tmp / "objects", progress=False)
  gen_s = time.perf_counter() - t
  scenes = sample_scenes(objset, args.scenes_per_object, 0)
  if args.per_category:
    keep, seen = set(), {}
    for n in sorted(objset.names()):
      c = objset.entry(n).category
      if seen.get(c, 0) < args.per_category:
        keep.add(n)
        seen[c] = seen.get(c, 0) + 1
    scenes = [s for s in scenes if s.object_name in keep]
  triples = [(s.scene_id, objset.asset(s.object_name), s.pose) for s in scenes]
  job = LabelJob(num_seeds=args.num_seeds, per_seed=args.per_seed, backend="mjx", batch_size=args.batch)
  settings = LABEL_SETTINGS.replace(piece_bins=tuple(args.piece_bins))
  stats: dict = {}
  t = time.perf_counter()
  # A run cut short by ``timeout`` (SIGTERM) still reports the groups it finished.
  signal.signal(signal.SIGTERM, _interrupt)
  finished = True
  try:
    label_scenes(triples, tmp / "labels", settings, 0, job=job, progress=True, stats=stats)
  except KeyboardInterrupt:
    finished = False
  total_s = time.perf_counter() - t
  groups = stats.get("groups", [])
  grasps = sum(g["grasps"] for g in groups)
  label_s = sum(g["seconds"] for g in groups)
  # Steady rate: each new program's first call carries its compilation; leave those calls out.
  steady_s = label_s - sum(g["first_call_s"] for g in groups if g["new_program"])
  first_grasps = sum(min(g["grasps"], args.batch) for g in groups if g["new_program"])
  result = {
      "benchmark": "labelling job (multi-scene MJX)", "set": args.set, "scenes": len(triples), "finished": finished,
      "job": job.to_dict(), "piece_bins": list(args.piece_bins), "devices": [str(d) for d in jax.devices()],
      "device_kind": jax.devices()[0].device_kind, "jax": jax.__version__,
      "machine": {"cpus": os.cpu_count(), "python": platform.python_version()},
      "generate_s": round(gen_s, 2), "prepare_s": stats.get("prepare_s"),
      "programs": sum(1 for g in groups if g["new_program"]), "groups": groups,
      "grasps": grasps, "label_s": round(label_s, 2), "total_s": round(total_s, 2),
      "grasps_per_s_with_compile": round(grasps / max(label_s, 1e-9), 1),
      # None when every call was a compiling first call (nothing steady to time).
      "grasps_per_s_steady": (round((grasps - first_grasps) / steady_s, 1)
                              if grasps > first_grasps and steady_s > 0 else None),
      "compile_s_estimate": round(sum(g["first_call_s"] for g in groups if g["new_program"]), 2),
  }
  print(json.dumps({k: v for k, v in result.items() if k != "groups"}, indent=1))
  if args.out:
    from dggn_jax.io import atomic_write_json
    atomic_write_json(args.out, result)
  return 0


if __name__ == "__main__":
  raise SystemExit(main())
