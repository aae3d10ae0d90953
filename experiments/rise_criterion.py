"""How many grasps the trial's rise test fails although the object is still held: C MuJoCo.

    python experiments/rise_criterion.py [--objects 3] [--out experiments/results/rise_criterion.json]

The paper labels a grasp a success "if the object is between the gripper fingers after closing and
lifting". The trial (``dggn_jax.sim.trial``) asks for that (``held``: both pads touch the object at
the end) **and** for the object's frame (its base centre) to rise ``min_object_rise`` (10 cm) of
the hand's 15 cm lift. An object that turns in the grip and hangs from a handle, spout or rim is
held but its base rises less. This counts, per category, the labelling grasps (antipodal seeds and
their appendix perturbations, 5 cm / 20 deg) that are held at the end but fail only the rise test,
and how far those rose, at the labeller's settings (``LABEL_SETTINGS``; early exit only skips
trials that cannot be held). Plates give no seeds (see ``experiments/hard_categories.py``).

Objects and scenes: ``hard_categories.scene_model`` (``generate_object(category, i)``, ``sample_scene``
with ``default_rng(i)``) for i < --objects; 10 seeds and 30 perturbations of each per object.
"""

from __future__ import annotations

import argparse
import platform
import time

import mujoco
import numpy as np

from dggn_jax.io import atomic_write_json
from dggn_jax.sim.reference import run_reference
from dggn_jax.sim.seeds import antipodal_seeds, perturb
from dggn_jax.sim.settings import LABEL_SETTINGS
from hard_categories import scene_model, summary

CATEGORIES = ("bottle", "bowl", "cup", "mug", "sugarbowl", "teapot")
SEEDS, PER_SEED = 10, 30


def category_row(category: str, n_objects: int) -> dict:
  grasps = success = 0
  rises: list[float] = []
  for i in range(n_objects):
    asset, tm, rng = scene_model(category, i, LABEL_SETTINGS)
    seeds = antipodal_seeds(tm, asset, SEEDS, rng)
    if len(seeds) == 0:
      continue
    perturbed, _ = perturb(seeds, PER_SEED, rng)
    r = run_reference(tm, np.concatenate([seeds, perturbed]), processes=1)
    held_only = r["valid"] & ~r["in_collision"] & r["held"] & ~r["success"]
    grasps += len(r["success"])
    success += int(r["success"].sum())
    rises += [float(v) for v in r["object_rise"][held_only]]
  return {"category": category, "objects": n_objects, "grasps": grasps, "success": success,
          "held_but_rise_short": len(rises), "their_rise_m": summary(rises, 4, ("min", "median", "max")),
          "success_if_held_and_rise_ge_5cm": success + int((np.array(rises) >= 0.05).sum())}


def main() -> int:
  ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
  ap.add_argument("--objects", type=int, default=3, help="objects per category")
  ap.add_argument("--out", default="experiments/results/rise_criterion.json")
  args = ap.parse_args()
  t0 = time.perf_counter()
  rows = []
  for category in CATEGORIES:
    rows.append(category_row(category, args.objects))
    print(rows[-1], flush=True)
  result = {"settings": "LABEL_SETTINGS", "min_object_rise_m": LABEL_SETTINGS.min_object_rise,
            "lift_height_m": LABEL_SETTINGS.lift_height, "mujoco": mujoco.__version__,
            "machine": platform.node(), "rows": rows, "seconds": round(time.perf_counter() - t0, 1)}
  print(f"wrote {atomic_write_json(args.out, result)} ({result['seconds']} s)")
  return 0


if __name__ == "__main__":
  raise SystemExit(main())
