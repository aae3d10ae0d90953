"""Seed grasps per category before and after verified seeds with top-down pinches. C MuJoCo.

    python experiments/seed_categories.py [--objects 1] [--scenes 1] [--draws 200] [--processes 2]
        [--out experiments/results/seed_categories.json]

Per vr101 test object (the first ``--objects`` of each category, the set generated into a temporary
directory) and scene (``sample_scene`` with ``scene_rng(k, name)``), at the labelling settings:

* **before**: ``antipodal_seeds`` (the sampler before ``LabelJob.verify_seeds``), 10 seeds wanted;
  every seed found is run once unperturbed (its verified fraction, which that sampler never checked);
* **after**: ``verified_seeds`` (antipodal and top-pinch candidates, kept only if the unperturbed
  grasp succeeds), 10 wanted: candidates tried, seeds kept, verified fraction.

Then ``--draws`` appendix perturbations (5 cm / 20 deg) of each seed are labelled; the success
rate p gives the draws per seed that a balanced set of 100 (50 successes, 50 failures) needs in
expectation, max(50 / p, 50 / (1 - p)). About 4 minutes with the defaults on a 2-core CPU.
"""

from __future__ import annotations

import argparse
import platform
import tempfile
import time

import mujoco
import numpy as np

from dggn_jax.io import atomic_write_json
from dggn_jax.objects.sets import generate_standard_set
from dggn_jax.scenes import sample_scene, scene_rng
from dggn_jax.sim.gripper import GripperSpec
from dggn_jax.sim.model import build_trial_model
from dggn_jax.sim.reference import run_reference
from dggn_jax.sim.seeds import POS_STD, ROT_STD, antipodal_seeds, perturb, verified_seeds
from dggn_jax.sim.settings import LABEL_SETTINGS
from dggn_jax.versions import host_line

CATEGORIES = ("bottle", "bowl", "cup", "plate", "mug", "sugarbowl", "teapot")
NUM_SEEDS = 10
HALF = 50  # successes (and failures) per seed of a balanced set of 100


def draws_needed(p: float) -> float | None:
  """Expected draws per seed for HALF successes and HALF failures at success rate ``p``."""
  return None if p <= 0 or p >= 1 else round(max(HALF / p, HALF / (1 - p)))


def perturbation_row(tm, seeds: np.ndarray, draws: int, rng, processes: int) -> dict:
  if not len(seeds):
    return {"perturbed": 0, "perturbed_success": 0, "success_rate": None}
  acts, idx = perturb(seeds, draws, rng, pos_std=POS_STD, rot_std=ROT_STD)
  ok = run_reference(tm, acts, processes=processes)["success"]
  per_seed = np.bincount(idx, weights=ok, minlength=len(seeds))
  return {"perturbed": len(acts), "perturbed_success": int(ok.sum()),
          "success_rate": round(float(ok.mean()), 5),
          "seeds_with_a_success": int((per_seed > 0).sum())}


def scene_rows(asset, k: int, draws: int, processes: int) -> dict:
  pose, _ = sample_scene(asset, scene_rng(k, asset.name))
  tm = build_trial_model(asset, pose, GripperSpec(), LABEL_SETTINGS)
  out = {}
  rng = np.random.default_rng([k, 1])
  t0 = time.perf_counter()
  seeds = antipodal_seeds(tm, asset, NUM_SEEDS, rng)
  ok = run_reference(tm, seeds, processes=processes)["success"] if len(seeds) else np.zeros(0, bool)
  out["before"] = {"candidates": len(seeds), "seeds": len(seeds), "seed_s": round(time.perf_counter() - t0, 2),
                   "verified_fraction": round(float(ok.mean()), 3) if len(seeds) else None,
                   **perturbation_row(tm, seeds, draws, rng, processes)}
  rng = np.random.default_rng([k, 2])
  t0 = time.perf_counter()
  seeds, counts = verified_seeds(tm, asset, NUM_SEEDS, rng, processes=processes)
  tried = counts["seed_candidates"]
  out["after"] = {"candidates": tried, "seeds": len(seeds), "seed_s": round(time.perf_counter() - t0, 2),
                  "verified_fraction": round(1 - counts["seeds_unverified"] / tried, 3) if tried else None,
                  **perturbation_row(tm, seeds, draws, rng, processes)}
  return out


def summary(rows: list[dict], which: str) -> dict:
  """Pooled over a category's scenes: seeds, candidates, verified fraction, success rate, draws."""
  r = [x[which] for x in rows]
  cand, seeds = sum(x["candidates"] for x in r), sum(x["seeds"] for x in r)
  verified = [x["verified_fraction"] * x["candidates"] for x in r if x["verified_fraction"] is not None]
  n, s = sum(x["perturbed"] for x in r), sum(x["perturbed_success"] for x in r)
  p = s / n if n else 0.0
  return {"scenes": len(r), "candidates": cand, "seeds": seeds,
          "verified_fraction": round(sum(verified) / cand, 3) if cand else None,
          "perturbed": n, "perturbed_success": s, "success_rate": round(p, 5) if n else None,
          "draws_per_seed_for_balanced_100": draws_needed(p)}


def main() -> int:
  ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
  ap.add_argument("--objects", type=int, default=1, help="test objects per category")
  ap.add_argument("--scenes", type=int, default=1, help="scenes per object")
  ap.add_argument("--draws", type=int, default=200, help="perturbations per seed (5 cm / 20 deg)")
  ap.add_argument("--processes", type=int, default=2, help="C MuJoCo processes")
  ap.add_argument("--categories", nargs="+", default=list(CATEGORIES))
  ap.add_argument("--out", default="experiments/results/seed_categories.json")
  args = ap.parse_args()
  t0 = time.perf_counter()
  rows, table = [], {}
  with tempfile.TemporaryDirectory() as tmp:
    objects = generate_standard_set("vr101", tmp)
    for category in args.categories:
      mine = []
      for name in objects.names("test", category=category)[:args.objects]:
        asset = objects.asset(name)
        for k in range(args.scenes):
          row = {"category": category, "object": name, "scene": k,
                 **scene_rows(asset, k, args.draws, args.processes)}
          print(row, flush=True)
          mine.append(row)
      rows += mine
      table[category] = {w: summary(mine, w) for w in ("before", "after")}
      print(category, table[category], flush=True)
  result = {"settings": "LABEL_SETTINGS", "gripper": GripperSpec().to_dict(), "noise": {"pos_std": POS_STD, "rot_std": ROT_STD},
            "seeds_wanted": NUM_SEEDS, "draws_per_seed": args.draws, "mujoco": mujoco.__version__,
            "machine": platform.node(), "cpu": host_line(), "per_category": table, "rows": rows,
            "seconds": round(time.perf_counter() - t0, 1)}
  print(f"wrote {atomic_write_json(args.out, result)} ({result['seconds']} s)")
  return 0


if __name__ == "__main__":
  raise SystemExit(main())
