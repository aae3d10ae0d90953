"""Held grasps that fail the trial's rise test, and whether those objects still touch the table.

    python experiments/rise_criterion.py [--objects 3] [--out experiments/results/rise_criterion.json]

The paper labels a grasp a success "if the object is between the gripper fingers after closing and
lifting". The trial (``dggn_jax.sim.trial``) asks for that (``held``: both pads touch the object at
the end) **and** for the object's frame (its base centre) to rise ``min_object_rise`` (10 cm) of
the hand's 15 cm lift. An object that turns in the grip and hangs from a handle, spout or rim is
held but its base rises less. This counts, per category, the labelling grasps (antipodal seeds and
their appendix perturbations, 5 cm / 20 deg) that are held at the end but fail only the rise test,
how far those rose, and, for them and for the successes, whether the object still touches the
table when the trial ends (an object-table contact with distance < 0): held but leaning on the
table is not lifted. Settings: the labeller's (``LABEL_SETTINGS``; early exit only skips trials
that cannot be held). Plates give no seeds; their row holds ``hard_categories.rim_grasps``, the
grasps placed by hand on the rim (reference settings there, as in ``hard_categories``).

Objects and scenes: ``hard_categories.scene_model`` (``generate_object(category, i)``, ``sample_scene``
with ``default_rng(i)``) for i < --objects; 10 seeds and 30 perturbations of each per object.
About 1 minute on a 2-core CPU (mujoco 4.1.0).
"""

from __future__ import annotations

import argparse
import platform
import time

import mujoco
import numpy as np

from dggn_jax.io import atomic_write_json
from dggn_jax.sim.reference import contacts, reference_trial
from dggn_jax.sim.seeds import antipodal_seeds, perturb
from dggn_jax.sim.settings import LABEL_SETTINGS, REFERENCE_SETTINGS
from dggn_jax.versions import host_line
from hard_categories import rim_grasps, scene_model, summary

CATEGORIES = ("bottle", "bowl", "cup", "mug", "sugarbowl", "teapot")
SEEDS, PER_SEED = 10, 30


def touches_table(tm, data: mujoco.MjData) -> bool:
  """True if any object piece penetrates the table in ``data`` (contacts of the last step)."""
  dist, geom = contacts(data)
  pair = np.isin(geom, tm.object_geoms).any(axis=1) & (geom == tm.table_geom).any(axis=1)
  return bool(np.any(pair & (dist < 0.0)))


def trials(tm, actions) -> list[tuple[dict, bool]]:
  """(reference_trial result, object touches the table at the end) per action; the contact is
  asked only of trials that ran to the end (``held``), whose ``data`` then holds the last step."""
  data, check = mujoco.MjData(tm.mj_model), mujoco.MjData(tm.check_model)
  out = []
  for a in actions:
    r = reference_trial(tm, a, data, check)
    out.append((r, r["held"] and touches_table(tm, data)))
  return out


def row(category: str, runs: list[tuple[dict, bool]], n_objects: int) -> dict:
  succ = [t for r, t in runs if r["success"]]
  short = [(r["object_rise"], t) for r, t in runs
           if r["valid"] and not r["in_collision"] and r["held"] and not r["success"]]
  rises = [v for v, _ in short]
  return {"category": category, "objects": n_objects, "grasps": len(runs), "success": len(succ),
          "success_touching_table": int(sum(succ)),
          "held_but_rise_short": len(short), "their_rise_m": summary(rises, 4, ("min", "median", "max")),
          "held_but_rise_short_touching_table": int(sum(t for _, t in short)),
          "success_if_held_and_rise_ge_5cm": len(succ) + sum(v >= 0.05 for v in rises),
          "success_if_held_and_clear_of_table": sum(not t for _, t in short) + len(succ) - int(sum(succ))}


def category_row(category: str, n_objects: int) -> dict:
  runs = []
  for i in range(n_objects):
    asset, tm, rng = scene_model(category, i, LABEL_SETTINGS)
    seeds = antipodal_seeds(tm, asset, SEEDS, rng)
    if len(seeds) == 0:
      continue
    perturbed, _ = perturb(seeds, PER_SEED, rng)
    runs += trials(tm, np.concatenate([seeds, perturbed]))
  return row(category, runs, n_objects)


def plate_row(n_objects: int) -> dict:
  runs = []
  for i in range(n_objects):
    asset, tm, _ = scene_model("plate", i, REFERENCE_SETTINGS)
    runs += trials(tm, rim_grasps(asset, tm)[0])
  return {**row("plate", runs, n_objects), "grasps_from": "hard_categories.rim_grasps",
          "settings": "REFERENCE_SETTINGS"}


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
  rows.append(plate_row(args.objects))
  print(rows[-1], flush=True)
  result = {"settings": "LABEL_SETTINGS", "min_object_rise_m": LABEL_SETTINGS.min_object_rise,
            "lift_height_m": LABEL_SETTINGS.lift_height, "mujoco": mujoco.__version__,
            "machine": platform.node(), "cpu": host_line(), "rows": rows, "seconds": round(time.perf_counter() - t0, 1)}
  print(f"wrote {atomic_write_json(args.out, result)} ({result['seconds']} s)")
  return 0


if __name__ == "__main__":
  raise SystemExit(main())
