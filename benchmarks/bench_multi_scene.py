"""Per-scene vs multi-scene MJX batches: what a batched (per-row) model costs per grasp.

One object (first of ``--category`` in the standard set) in two scenes (two rest poses, so one
collision structure). Times, after a compile call, ``--batch`` grasps per call for:

* ``per_scene``: ``BatchLabeller`` (the model broadcast to every grasp);
* ``multi_1``: ``MultiSceneLabeller`` with every row from one scene (model batched per row);
* ``multi_2``: the same with rows alternating between the two scenes.

  python benchmarks/bench_multi_scene.py --batch 8192 --out $OUT/multi_scene.json     # GPU
  python benchmarks/bench_multi_scene.py --batch 16 --row 8 --repeats 1                # CPU smoke
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time

import numpy as np


def main() -> int:
  ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
  ap.add_argument("--category", default="bottle")
  ap.add_argument("--batch", type=int, default=8192)
  ap.add_argument("--row", type=int, default=128)
  ap.add_argument("--repeats", type=int, default=3)
  ap.add_argument("--out", default=None)
  args = ap.parse_args()

  import jax
  from dggn_jax.objects.sets import generate_set
  from dggn_jax.scenes import sample_scenes
  from dggn_jax.sim.label import BatchLabeller
  from dggn_jax.sim.model import build_trial_model
  from dggn_jax.sim.multi import MultiSceneLabeller, structure_key
  from dggn_jax.sim.seeds import antipodal_seeds, perturb
  from dggn_jax.sim.settings import LABEL_SETTINGS
  from dggn_jax.sim.trial import make_mjx_trial

  objset = generate_set(tempfile.mkdtemp(prefix="bench_multi_"), {args.category: 1}, 0)
  scenes = sample_scenes(objset, 2, 0)
  rng = np.random.default_rng(0)
  trials, actions = [], []
  for s in scenes:
    asset = objset.asset(s.object_name)
    tm = build_trial_model(asset, s.pose, settings=LABEL_SETTINGS)
    seeds = antipodal_seeds(tm, asset, 10, rng)
    a, _ = perturb(seeds, args.batch // max(len(seeds), 1) + 1, rng)
    trials.append(make_mjx_trial(tm))
    actions.append(a[:args.batch].astype(np.float32))
  assert structure_key(trials[0]) == structure_key(trials[1])

  def timed(fn):
    t = time.perf_counter()
    fn()
    first = time.perf_counter() - t
    runs = []
    for _ in range(args.repeats):
      t = time.perf_counter()
      fn()
      runs.append(time.perf_counter() - t)
    best = min(runs)
    return {"first_call_s": round(first, 2), "call_s": round(best, 4),
            "grasps_per_s": round(args.batch / best, 1)}

  out = {"benchmark": "per-scene vs multi-scene MJX batches", "category": args.category,
         "pieces": len(objset.asset(objset.names()[0]).pieces), "batch": args.batch, "row": args.row,
         "device_kind": jax.devices()[0].device_kind, "jax": jax.__version__}
  per = BatchLabeller(trials[0], args.batch)
  out["per_scene"] = timed(lambda: per(actions[0]))
  multi = MultiSceneLabeller(args.row, args.batch // args.row)
  out["multi_1"] = timed(lambda: multi([trials[0]], [actions[0]]))
  half = args.batch // 2
  out["multi_2"] = timed(lambda: multi(trials, [actions[0][:half], actions[1][:half]]))
  same = multi([trials[0]], [actions[0]])[0]["success"]
  ref = per(actions[0])["success"]
  out["labels_equal"] = bool(np.array_equal(same, ref))
  print(json.dumps(out, indent=1))
  if args.out:
    from dggn_jax.io import atomic_write_json
    atomic_write_json(args.out, out)
  return 0


if __name__ == "__main__":
  raise SystemExit(main())
