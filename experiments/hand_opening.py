"""Are sugar bowls and teapots hard because they are wider than the hand opens? C MuJoCo.

    python experiments/hand_opening.py [--objects 3] [--openings 0.08 0.14] [--out experiments/results/hand_opening.json]

The generator's sugar bowls (radius 4-6 cm) and teapots (6-9 cm) are at least as wide as the
gripper's 8 cm opening (``GripperSpec.max_opening``), so the antipodal sampler can only pair
points on knobs, handles, ears and spouts, which are small and off the centre of mass. Here the
same labelling protocol runs with the hand as built and with a wider opening (the rest of the
hand unchanged; the 20 cm palm spans both open fingers up to 17.6 cm): per object 10 antipodal
seeds (the sampler pairs only points the open hand can straddle) and 30 appendix perturbations
of each (5 cm / 20 deg), at the labeller's settings (``LABEL_SETTINGS``). Cups and mugs (radius
3-5 cm) are the control. Reported per category and opening: seeds found, how many of them
succeed unperturbed, grasps and successes.

For each wider hand the row also runs the standard hand's own unperturbed seeds with it
(``standard_hand_seeds_succeeding``, against the standard row's ``seeds_succeeding``): that tells
whether a wider hand changes the grasp itself, not only the seeds it is offered. (It does: aimed
at the same pose, the wider open fingers sweep over more of the object and may close on another
part, see README.) The standard hand always runs, whether or not --openings names it.

Objects and scenes: ``hard_categories.scene_model`` for i < --objects (as ``rise_criterion``).
About 1 minute on a 2-core CPU.
"""

from __future__ import annotations

import argparse
import dataclasses
import platform
import time

import mujoco
import numpy as np

from dggn_jax.io import atomic_write_json
from dggn_jax.sim.gripper import GripperSpec
from dggn_jax.sim.reference import reference_trials
from dggn_jax.sim.seeds import antipodal_seeds, perturb
from dggn_jax.sim.settings import LABEL_SETTINGS
from dggn_jax.versions import host_line
from hard_categories import scene_model

CATEGORIES = ("cup", "mug", "sugarbowl", "teapot")
SEEDS, PER_SEED = 10, 30


def category_row(category: str, gripper: GripperSpec, n_objects: int) -> dict:
  grasps = success = seed_success = n_seeds = 0
  for i in range(n_objects):
    asset, tm, rng = scene_model(category, i, LABEL_SETTINGS, gripper)
    seeds = antipodal_seeds(tm, asset, SEEDS, rng)
    if len(seeds) == 0:
      continue
    perturbed, _ = perturb(seeds, PER_SEED, rng)
    r = reference_trials(tm, np.concatenate([seeds, perturbed]))
    n_seeds += len(seeds)
    grasps += len(r["success"])
    success += int(r["success"].sum())
    seed_success += int(r["success"][:len(seeds)].sum())
  return {"category": category, "max_opening_m": gripper.max_opening, "objects": n_objects,
          "seeds": n_seeds, "seeds_succeeding": seed_success, "grasps": grasps, "success": success,
          "success_pct": round(100 * success / max(grasps, 1), 2)}


def standard_seeds_succeeding(category: str, gripper: GripperSpec, n_objects: int) -> int:
  """How many of the standard hand's unperturbed seeds succeed with ``gripper``."""
  success = 0
  for i in range(n_objects):
    asset, tm, rng = scene_model(category, i, LABEL_SETTINGS)
    seeds = antipodal_seeds(tm, asset, SEEDS, rng)
    if len(seeds):
      _, tm_other, _ = scene_model(category, i, LABEL_SETTINGS, gripper)
      success += int(reference_trials(tm_other, seeds)["success"].sum())
  return success


def main() -> int:
  ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
  ap.add_argument("--objects", type=int, default=3, help="objects per category")
  ap.add_argument("--openings", type=float, nargs="+", default=[0.08, 0.14], help="max_opening values (m); the standard hand (0.08) always runs")
  ap.add_argument("--out", default="experiments/results/hand_opening.json")
  args = ap.parse_args()
  t0 = time.perf_counter()
  standard = GripperSpec()
  rows = []
  for opening in sorted({standard.max_opening, *args.openings}):
    gripper = dataclasses.replace(standard, max_opening=opening)  # validates the palm span
    for category in CATEGORIES:
      rows.append(category_row(category, gripper, args.objects))
      if gripper != standard:
        rows[-1]["standard_hand_seeds_succeeding"] = standard_seeds_succeeding(category, gripper, args.objects)
      print(rows[-1], flush=True)
  result = {"settings": "LABEL_SETTINGS", "gripper": standard.to_dict(), "mujoco": mujoco.__version__,
            "machine": platform.node(), "cpu": host_line(), "rows": rows, "seconds": round(time.perf_counter() - t0, 1)}
  print(f"wrote {atomic_write_json(args.out, result)} ({result['seconds']} s)")
  return 0


if __name__ == "__main__":
  raise SystemExit(main())
