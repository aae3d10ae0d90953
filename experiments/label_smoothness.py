"""How much a grasp's label changes when the grasp moves by a millimetre or a degree.

    python experiments/label_smoothness.py [--objects 3] [--out experiments/results/label_smoothness.json]

The outcome classifiers see the grasp exactly (it is an input) but the object only through a
128 x 128 depth image (a pixel is 2.5-3.3 mm at the rig's 35-45 cm) and, for DGGN, a 32^3 grid
(a voxel is 11 mm). If a grasp's label flips when the hand moves by a millimetre, no model
of that resolution can predict it, and the paper-form tables have a ceiling below 100 %. This
measures it: per object, perturbations of antipodal seeds are labelled, drawn as the recipes'
balanced evaluation sets draw them (2 cm / 10 deg) and, apart, as the appendix's training grasps
(5 cm / 20 deg) (``DRAWS``); from each draw up to ``--keep`` successes and as many failures are
picked (a balanced sample, like the evaluation sets); each picked grasp is re-run ``--copies``
times moved by a small Gaussian (position std per axis, Euler-angle std per axis) at each of
``SCALES``.

Per category and scale it reports how often a moved copy keeps the original label, for successes
and failures apart (failures whose start is in collision apart too: a hand inside the object is
seen in any image), and the **majority ceiling**: the fraction of picked grasps whose label equals
the majority label of its moved copies (ties count a half), averaged over successes and failures
as a balanced-set accuracy is. A model that could only know the grasp to within that scale scores
about that on a balanced set. Settings: the labeller's (``LABEL_SETTINGS``).

Objects and scenes: ``hard_categories.scene_model`` (``generate_object(category, i)``, ``sample_scene``
with ``default_rng(i)``) for i < --objects. Plates give no seeds (see hard_categories) and are
left out. About 2 minutes on a 2-core CPU (18 objects, 4 seeds and 250 perturbations each per draw).
"""

from __future__ import annotations

import argparse
import math
import platform
import time

import mujoco
import numpy as np

from dggn_jax.io import atomic_write_json
from dggn_jax.sim.reference import ReferencePool
from dggn_jax.sim.seeds import antipodal_seeds, perturb
from dggn_jax.sim.settings import LABEL_SETTINGS
from dggn_jax.versions import host_line
from hard_categories import scene_model

CATEGORIES = ("bottle", "bowl", "cup", "mug", "sugarbowl", "teapot")
SCALES = ((0.001, 1.0), (0.003, 3.0), (0.01, 5.0))  # (position std m, rotation std deg) per axis
# where the picked grasps come from: the recipes' balanced evaluation sets, the appendix (training)
DRAWS = {"evaluation_sets": (0.02, 10.0), "appendix": (0.05, 20.0)}


def scale_name(pos: float, rot_deg: float) -> str:
  return f"{1e3 * pos:g}mm_{rot_deg:g}deg"


def pick(labels: np.ndarray, valid: np.ndarray, keep: int, rng: np.random.Generator) -> np.ndarray:
  """Indices of up to ``keep`` valid successes and up to ``keep`` valid failures, at random."""
  out = []
  for want in (True, False):
    idx = np.flatnonzero(valid & (labels == want))
    out.append(rng.choice(idx, size=min(keep, len(idx)), replace=False))
  return np.concatenate(out).astype(np.int64)


def agreement(orig: np.ndarray, copies: np.ndarray) -> dict:
  """orig (n,) labels, copies (n, k) labels of the moved copies: the share of copies that keep
  their grasp's label, and the share of grasps whose label is the copies' majority (ties 1/2)."""
  if len(orig) == 0:
    return {"grasps": 0, "copies_agree": None, "majority_agrees": None}
  same = copies == orig[:, None]
  frac = same.mean(axis=1)
  majority = np.where(frac > 0.5, 1.0, np.where(frac == 0.5, 0.5, 0.0))
  return {"grasps": int(len(orig)), "copies_agree": round(float(same.mean()), 4),
          "majority_agrees": round(float(majority.mean()), 4)}


def summarise(rows: list[dict]) -> dict:
  """Per scale: the pooled successes' and failures' agreement and the balanced ceiling."""
  out = {}
  for name in rows[0]["moved"]:
    parts = {}
    for kind in ("success", "failure", "failure_in_collision", "failure_free_start"):
      orig = np.concatenate([r["moved"][name][kind]["orig"] for r in rows])
      copies = np.concatenate([r["moved"][name][kind]["copies"] for r in rows])
      parts[kind] = agreement(orig, copies)
    s, f = parts["success"]["majority_agrees"], parts["failure"]["majority_agrees"]
    parts["balanced_majority_ceiling"] = None if s is None or f is None else round(0.5 * (s + f), 4)
    out[name] = parts
  return out


def measure(objects: list, pool: ReferencePool, draw: tuple[float, float], args) -> dict:
  """Label ``args.per_seed`` perturbations of each object's seeds drawn at ``draw`` (position std m,
  rotation std deg), pick a balanced sample, move it at every scale; the result block of one draw."""
  pos_draw, rot_draw = draw
  acts = [perturb(seeds, args.per_seed, rng, pos_std=pos_draw, rot_std=math.radians(rot_draw))[0]
          for _, _, rng, seeds in objects]
  labelled = pool.run_many(list(enumerate(acts)))
  idx = [pick(r["success"], r["valid"], args.keep, o[2]) for o, r in zip(objects, labelled)]
  ks = [k for k in range(len(objects)) if len(idx[k])]  # objects with something picked
  again = dict(zip(ks, pool.run_many([(k, acts[k][idx[k]]) for k in ks])))
  moved = {}
  for pos, rot in SCALES:
    groups = [(k, perturb(acts[k][idx[k]], args.copies, objects[k][2], pos_std=pos,
                          rot_std=math.radians(rot))[0]) for k in ks]
    moved[scale_name(pos, rot)] = dict(zip(ks, pool.run_many(groups)))
  rows, by_cat = [], {}
  for k, ((category, asset, _, _), res) in enumerate(zip(objects, labelled)):
    row = {"category": category, "object": asset.name, "perturbed": len(acts[k]),
           "success": int(res["success"].sum()), "picked": len(idx[k]), "moved": {}}
    if k in again:
      orig, coll = res["success"][idx[k]], res["in_collision"][idx[k]]
      # the picked grasps were run a second time: C MuJoCo is deterministic, the labels must repeat
      row["rerun_identical"] = bool(np.array_equal(again[k]["success"], orig))
      masks = {"success": orig, "failure": ~orig, "failure_in_collision": ~orig & coll,
               "failure_free_start": ~orig & ~coll}
      for name, res_k in moved.items():
        copies = res_k[k]["success"].reshape(len(orig), args.copies)
        row["moved"][name] = {kind: {"orig": orig[m], "copies": copies[m]} for kind, m in masks.items()}
      by_cat.setdefault(category, []).append(row)
    rows.append(row)
  block = {"draw": {"pos_std_m": pos_draw, "rot_std_deg": rot_draw},
           "per_category": {c: summarise(rs) for c, rs in by_cat.items()},
           "all": summarise([r for rs in by_cat.values() for r in rs]),
           "objects": [{k: v for k, v in r.items() if k != "moved"} for r in rows]}
  for name, parts in block["all"].items():
    print(f"drawn at {pos_draw} m / {rot_draw} deg, moved {name}: success kept "
          f"{parts['success']['copies_agree']} of {parts['success']['grasps']}, failure kept "
          f"{parts['failure']['copies_agree']} of {parts['failure']['grasps']} (free start "
          f"{parts['failure_free_start']['copies_agree']}), balanced majority ceiling "
          f"{parts['balanced_majority_ceiling']}", flush=True)
  return block


def main() -> int:
  ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
  ap.add_argument("--objects", type=int, default=3, help="objects per category")
  ap.add_argument("--seeds", type=int, default=4, help="antipodal seeds per object")
  ap.add_argument("--per-seed", type=int, default=250, help="perturbations per seed and draw")
  ap.add_argument("--keep", type=int, default=10, help="successes (and failures) picked per object")
  ap.add_argument("--copies", type=int, default=10, help="moved copies per picked grasp and scale")
  ap.add_argument("--processes", type=int, default=0, help="C MuJoCo processes (0: all cores)")
  ap.add_argument("--out", default="experiments/results/label_smoothness.json")
  args = ap.parse_args()
  t0 = time.perf_counter()
  objects = []  # (category, asset, rng, seeds); the trial models go to the pool in this order
  tms = []
  for category in CATEGORIES:
    for i in range(args.objects):
      asset, tm, rng = scene_model(category, i, LABEL_SETTINGS)
      seeds = antipodal_seeds(tm, asset, args.seeds, rng)
      if len(seeds):
        objects.append((category, asset, rng, seeds))
        tms.append(tm)
      print(f"{asset.name}: {len(seeds)} seeds", flush=True)
  with ReferencePool(tms, args.processes or None) as pool:
    draws = {name: measure(objects, pool, draw, args) for name, draw in DRAWS.items()}
  result = {
      "settings": "LABEL_SETTINGS", "scales": [{"pos_std_m": p, "rot_std_deg": r} for p, r in SCALES],
      "objects_per_category": args.objects, "seeds": args.seeds, "per_seed": args.per_seed,
      "keep": args.keep, "copies": args.copies, "mujoco": mujoco.__version__,
      "machine": platform.node(), "cpu": host_line(), "draws": draws, "seconds": round(time.perf_counter() - t0, 1)}
  print(f"wrote {atomic_write_json(args.out, result)} ({result['seconds']} s)")
  return 0


if __name__ == "__main__":
  raise SystemExit(main())
