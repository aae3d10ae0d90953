"""Why plates, sugar bowls and teapots give so few successes: two measurements in C MuJoCo.

    python experiments/hard_categories.py [--objects 3] [--out experiments/results/hard_categories.json]

1. **Plate rim grasps placed by hand.** The antipodal sampler finds no plate seed (its pairs cross
   the plate's thin wall with a vertical closing axis and the palm then reaches into the table). Is
   that the sampler or the hand? Here grasps are placed where a person would pinch a plate on a
   table: approach straight down, closing axis radial across the rim, pads centred on the rim at
   8 angles, fingertips 3, 6, 10 or 15 mm above the table, 0 or 4 mm further in. Each is run at the
   reference settings with the gripper as built, again with the pads given torsional and
   rolling friction (``condim`` 6, 0.05), in case the plate pivots out of point contacts, and again
   with a 10x stiffer finger servo: it pushes ``finger_kp`` x the travel left, so on a 4-6 mm rim
   (each finger 2-3 mm short of closed) it presses with 4-6 N of its 40 N limit; stiff, all 40 N.
   For the grasps that keep both pads on the plate after the lift it records how far the plate's
   frame rose (success needs ``min_object_rise``, 10 cm, of the hand's 15 cm) and how far it tilted.
2. **Verified seeds.** Sugar-bowl and teapot seeds succeed unperturbed only 20-50 % of the time
   (bottles, cups, mugs: about 100 %). Would keeping only the seeds that succeed in simulation,
   as a human demonstration does, raise the success rate of their appendix perturbations
   (5 cm / 20 deg)? Per object: 32 seeds, each run once; then 50 perturbations of each of up to 8
   succeeding and 8 failing seeds.

Objects: ``generate_object(category, i, name=f"{category}_{i}")`` for i < --objects, each in a scene from
``sample_scene`` with ``default_rng(i)``. About 4 minutes on a 2-core CPU (mujoco 4.1.0).
"""

from __future__ import annotations

import argparse
import math
import platform
import time

import mujoco
import numpy as np

from dggn_jax.io import atomic_write_json
from dggn_jax.objects.generators import generate_object
from dggn_jax.scenes import sample_scene
from dggn_jax.sim.gripper import GripperSpec
from dggn_jax.sim.model import build_trial_model
from dggn_jax.sim.reference import reference_trial, reference_trials
from dggn_jax.sim.seeds import antipodal_seeds, grasp_rotation, mat_to_euler, perturb
from dggn_jax.sim.settings import REFERENCE_SETTINGS
from dggn_jax.versions import host_line

TIP_HEIGHTS = (0.003, 0.006, 0.010, 0.015)  # m, fingertips above the table
INSETS = (0.0, 0.004)  # m, grasp centre further in from the rim's middle
ANGLES = 8
STIFF = 10.0  # finger servo gain factor of the third plate variant


def scene_model(category: str, i: int, settings=REFERENCE_SETTINGS, gripper: GripperSpec = GripperSpec()):
  asset = generate_object(category, i, name=f"{category}_{i}")
  rng = np.random.default_rng(i)
  pose, _ = sample_scene(asset, rng)
  return asset, build_trial_model(asset, pose, gripper, settings), rng


def summary(values, digits: int, stats=("median", "max")) -> dict | None:
  """{stat: value rounded to ``digits``} of ``values``, None when there are none."""
  fns = {"min": np.min, "median": np.median, "max": np.max}
  return {k: round(float(fns[k](values)), digits) for k in stats} if len(values) else None


def rim_grasps(asset, tm) -> tuple[np.ndarray, np.ndarray]:
  """Top-down grasps (n, 6) straddling the rim (+x radial, pads centred on the rim's middle) and
  each one's fingertip height above the table (n,)."""
  centre = np.asarray(tm.settled_pose.pos, np.float64)
  verts = np.asarray(asset.visual_vertices)
  radius = float(np.max(np.linalg.norm(verts[:, :2], axis=1)))
  wall = float(asset.metadata()["params"].get("wall", 0.005))
  half_finger = 0.5 * tm.gripper.finger_length
  out, tips = [], []
  for theta in np.linspace(0.0, 2 * math.pi, ANGLES, endpoint=False):
    radial = np.array([math.cos(theta), math.sin(theta), 0.0])
    R = grasp_rotation(radial, 0.0)  # approach straight down
    for tip in TIP_HEIGHTS:
      for inset in INSETS:
        p = centre + radial * (radius - 0.5 * wall - inset)
        p[2] = centre[2] + tip + half_finger  # the grasp frame sits at half the finger length
        out.append(np.concatenate([p, mat_to_euler(R)]))
        tips.append(tip)
  return np.array(out), np.array(tips)


def final_tilt_deg(tm, action) -> float:
  """The object's tilt (deg, its z axis against world z) at the end of one reference trial."""
  data = mujoco.MjData(tm.mj_model)
  reference_trial(tm, action, data)
  quat = data.qpos[tm.object_qposadr + 3:tm.object_qposadr + 7]
  mat = np.zeros(9)
  mujoco.mju_quat2Mat(mat, quat)
  return float(np.degrees(np.arccos(np.clip(mat[8], -1.0, 1.0))))


def plate_rims(n_objects: int) -> list[dict]:
  rows = []
  for i in range(n_objects):
    asset, tm, _ = scene_model("plate", i)
    acts, tips = rim_grasps(asset, tm)
    built = reference_trials(tm, acts)
    free = ~built["in_collision"]  # the trial's own start check (reference.initial_collision)
    model = tm.mj_model
    saved = model.geom_condim.copy(), model.geom_friction.copy()
    for g in tm.finger_geoms:
      model.geom_condim[g] = 6
      model.geom_friction[g, 1:] = 0.05
    soft = reference_trials(tm, acts)
    model.geom_condim[:], model.geom_friction[:] = saved
    kp = model.actuator_gainprm[:, 0].copy()
    model.actuator_gainprm[:, 0], model.actuator_biasprm[:, 1] = STIFF * kp, -STIFF * kp
    stiff = reference_trials(tm, acts)
    model.actuator_gainprm[:, 0], model.actuator_biasprm[:, 1] = kp, -kp
    held_rise = built["object_rise"][built["held"]]
    held_tilt = [final_tilt_deg(tm, a) for a in acts[built["held"]]]
    rows.append({
        "object": asset.name, "grasps": len(acts), "collision_free": int(free.sum()),
        "collision_free_by_tip_mm": {f"{1e3 * t:.0f}": int(free[tips == t].sum())
                                     for t in TIP_HEIGHTS},
        "pads_on_object_after_lift": int(built["held"].sum()), "success": int(built["success"].sum()),
        "max_object_rise_m": round(float(np.max(built["object_rise"])), 4),
        "held_object_rise_m": summary(held_rise, 4), "held_tilt_deg": summary(held_tilt, 1),
        "success_condim6": int(soft["success"].sum()), "held_condim6": int(soft["held"].sum()),
        "success_stiff_servo": int(stiff["success"].sum()), "held_stiff_servo": int(stiff["held"].sum()),
        "max_object_rise_stiff_servo_m": round(float(np.max(stiff["object_rise"])), 4)})
    print(f"plate {asset.name}: {rows[-1]}", flush=True)
  return rows


def verified_seeds(categories, n_objects: int, candidates: int = 32, per_seed: int = 50,
                   keep: int = 8) -> list[dict]:
  rows = []
  for category in categories:
    for i in range(n_objects):
      asset, tm, rng = scene_model(category, i)
      seeds = antipodal_seeds(tm, asset, candidates, rng)
      if len(seeds) == 0:
        rows.append({"category": category, "object": asset.name, "seeds": 0})
        continue
      ok = reference_trials(tm, seeds)["success"]
      row = {"category": category, "object": asset.name, "seeds": len(seeds),
             "seeds_succeeding": int(ok.sum())}
      for name, group in (("succeeding", seeds[ok][:keep]), ("failing", seeds[~ok][:keep])):
        if len(group):
          acts, _ = perturb(group, per_seed, rng)
          res = reference_trials(tm, acts)
          row[f"perturbed_{name}"] = {"seeds": len(group), "grasps": len(acts),
                                      "success": int(res["success"].sum())}
      rows.append(row)
      print(f"{category} {asset.name}: {row}", flush=True)
  return rows


def main() -> int:
  ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
  ap.add_argument("--objects", type=int, default=3, help="objects per category")
  ap.add_argument("--categories", nargs="+", default=["sugarbowl", "teapot", "mug", "bowl"],
                  help="categories for the verified-seed measurement")
  ap.add_argument("--out", default="experiments/results/hard_categories.json")
  args = ap.parse_args()
  t0 = time.perf_counter()
  result = {"settings": "REFERENCE_SETTINGS", "mujoco": mujoco.__version__, "machine": platform.node(), "cpu": host_line(),
            "plate_rim_grasps": plate_rims(args.objects),
            "verified_seeds": verified_seeds(args.categories, args.objects)}
  result["seconds"] = round(time.perf_counter() - t0, 1)
  print(f"wrote {atomic_write_json(args.out, result)} ({result['seconds']} s)")
  return 0


if __name__ == "__main__":
  raise SystemExit(main())
