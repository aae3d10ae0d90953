"""Labelled grasps per second: batched MJX (all local devices) vs C MuJoCo on all CPU cores.

Per object (one per category): antipodal seeds -> appendix perturbations -> one batch of
``--batch`` trials, timed after a separate compile call (median of ``--repeats``). In the same run:
the C MuJoCo trial over all cores (multiprocessing) at the same settings on grasps drawn from the
actions MJX was timed on (its pool's worker start-up timed apart, ``c_pool_startup_s``), and at the reference
settings (2 ms, Newton, 100 iterations) as the label ground truth; agreement = fraction of equal
labels between MJX at the labelling settings and C at the reference settings, on a mixed sample
(half near the seeds, 1 cm / 5 deg, where successes are common; half with the appendix's
5 cm / 20 deg), reported overall and per half.

  python benchmarks/bench_label.py --batch 32768 --out benchmarks/results   # GPU
  python benchmarks/bench_label.py --batch 64 --repeats 1 --agree 48        # CPU smoke (ratios only)

Objects: ``dggn_jax.objects.sets.generate_set`` when it exists, else the hand-built convex
primitives of ``dggn_jax.sim.primitives`` (box, 16-gon cylinder, 9-piece bowl); the JSON says which.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import statistics
import time
from pathlib import Path

import numpy as np


def objects(limit: int | None, use_primitives: bool):
  """(category, asset) pairs, fewest collision pieces first (cheapest compile first)."""
  generate_set = None
  if not use_primitives:
    try:
      from dggn_jax.objects.sets import generate_set
    except ImportError:
      pass
  if generate_set is not None:
    import tempfile
    objset = generate_set(tempfile.mkdtemp(prefix="bench_label_"), 1, 0)
    out = [(objset.entry(n).category, objset.asset(n)) for n in objset.names()]
    source = "dggn_jax.objects.sets.generate_set(per_category=1, seed=0)"
  else:
    from dggn_jax.sim.primitives import box_asset, bowl_asset, cylinder_asset
    out = [("box", box_asset()), ("cylinder", cylinder_asset()), ("bowl", bowl_asset())]
    source = "dggn_jax.sim.primitives (box, 16-gon cylinder, 9-piece bowl)"
  out.sort(key=lambda ca: (len(ca[1].pieces), ca[0]))
  return out[:limit], source


def pooled(rows: list[dict]) -> dict:
  """The objects together: all their timed grasps over all their timed seconds (MJX and C), and
  the ratio of the two, i.e. the rates of labelling one of each object."""
  mjx = sum(r["timed_grasps"] for r in rows) / sum(r["timed_grasps"] / r["mjx_grasps_per_s"] for r in rows)
  c = (sum(r["c_timed_grasps"] for r in rows)
       / sum(r["c_timed_grasps"] / r["c_all_cores_grasps_per_s"] for r in rows))
  return {"mjx_grasps_per_s_pooled": mjx, "c_all_cores_grasps_per_s_pooled": c, "speedup_vs_c_pooled": mjx / c,
          "agreement_pooled": sum(r["agreement"] * r["agreement_sample"] for r in rows)
          / sum(r["agreement_sample"] for r in rows)}


def warp_graph_mode(platform: str) -> str:
  from dggn_jax.sim.warp import graph_mode_name
  return graph_mode_name(platform) or "mujoco-mjx default"


def main() -> int:
  ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
  ap.add_argument("--batch", type=int, default=8192)
  ap.add_argument("--primitives", action="store_true", help="hand-built convex objects, not a set")
  ap.add_argument("--repeats", type=int, default=3)
  ap.add_argument("--grasps", type=int, default=0,
                  help="grasps per timed call (default: one batch); early_exit needs several batches "
                       "to gain (it packs the undecided grasps of all of them into fewer batches)")
  ap.add_argument("--agree", type=int, default=600, help="grasps per object for the agreement check")
  ap.add_argument("--cpu-grasps", type=int, default=0,
                  help="C timing sample per object, drawn from the MJX-timed actions (default: 200 per core)")
  ap.add_argument("--objects", type=int, default=None, help="limit the number of objects")
  ap.add_argument("--categories", nargs="*", default=None, help="only these categories")
  ap.add_argument("--skip-label", action="store_true",
                  help="time only the --extra configurations, not LABEL_SETTINGS itself")
  ap.add_argument("--backend", choices=("jax", "warp"), default="jax",
                  help="MJX implementation: jax (MJX-JAX, BatchLabeller) or warp (MuJoCo Warp kernels, "
                       "dggn_jax.sim.warp.WarpLabeller; needs warp-lang)")
  ap.add_argument("--contacts-per-grasp", type=int, default=None,
                  help="warp: contact pool slots per grasp (default dggn_jax.sim.warp.CONTACTS_PER_GRASP)")
  ap.add_argument("--group", type=int, default=0,
                  help="with --backend warp: also label this many grasps of every object on one "
                       "WarpGroupLabeller (one model for all the objects, as `dggn label` does; a "
                       "vr101 scene holds 1,000), timed, and compared with the per-object labels")
  ap.add_argument("--out", default="benchmarks/results")
  ap.add_argument("--time-budget", type=float, default=480.0, help="stop adding objects after (s)")
  ap.add_argument("--extra", action="append", default=[],
                  help='JSON TrialSettings overrides of LABEL_SETTINGS to time too, e.g. \'{"iterations": 4}\'')
  args = ap.parse_args()
  t_start = time.perf_counter()

  if args.backend == "warp":
    from dggn_jax.sim.warp import leave_gpu_memory_to_warp
    leave_gpu_memory_to_warp()  # before jax.devices() starts the GPU backend
  import jax
  from dggn_jax.scene import ObjectPose
  from dggn_jax.sim.label import BatchLabeller
  from dggn_jax.sim.model import build_trial_model
  from dggn_jax.sim.reference import ReferencePool
  from dggn_jax.sim.seeds import antipodal_seeds, perturb
  from dggn_jax.sim.settings import LABEL_SETTINGS, REFERENCE_SETTINGS
  from dggn_jax.sim.trial import make_mjx_trial

  devices = jax.devices()
  cores = os.cpu_count() or 1
  device_name = devices[0].device_kind.replace(" ", "_").lower()
  pose = ObjectPose((0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0))
  objs, source = objects(None, args.primitives)
  if args.categories:
    objs = [o for o in objs if o[0] in args.categories]
  objs = objs[:args.objects]
  print(f"{len(devices)} x {devices[0].device_kind}, {cores} CPU cores; objects: {source}", flush=True)
  configs = [("label", LABEL_SETTINGS)] * (not args.skip_label) + [
      (e, LABEL_SETTINGS.replace(**json.loads(e))) for e in args.extra]
  skipped = []

  def write(rows, complete):
    from dggn_jax.versions import host_line
    summary = {
        "device": str(devices[0].device_kind), "num_devices": len(devices),
        "platform": devices[0].platform, "cpu_cores": cores, "host": platform.node(), "cpu": host_line(),
        "jax": jax.__version__, "objects": source, "complete": complete, "skipped": skipped,
        "label_settings": LABEL_SETTINGS.to_dict(), "reference_settings": REFERENCE_SETTINGS.to_dict(),
        "by_config": {c: {
            "mjx_grasps_per_s_min": min(r["mjx_grasps_per_s"] for r in rs),
            "mjx_grasps_per_s_median": statistics.median(r["mjx_grasps_per_s"] for r in rs),
            "speedup_vs_c_min": min(r["speedup_vs_c_all_cores"] for r in rs),
            "agreement_min": min(r["agreement"] for r in rs),
            **pooled(rs)}
            for c in sorted({r["config"] for r in rows})
            for rs in [[r for r in rows if r["config"] == c]]},
        "xla_client_preallocate": os.environ.get("XLA_PYTHON_CLIENT_PREALLOCATE"),
        "warp_graph_mode": warp_graph_mode(devices[0].platform) if args.backend == "warp" else None,
        "group": group, "rows": rows, "wall_s": time.perf_counter() - t_start}
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    path = out / f"label_{device_name}{'_warp' if args.backend == 'warp' else ''}.json"
    path.write_text(json.dumps(summary, indent=2) + "\n")
    print(f"wrote {path}", flush=True)

  rows, group, members = [], None, []
  for (config, settings), (category, asset) in [(c, o) for o in objs for c in configs]:  # per object, every config
    if time.perf_counter() - t_start > args.time_budget:
      print(f"time budget reached; skipping {config} {category}", flush=True)
      skipped.append(f"{config}:{category}")
      continue
    rng = np.random.default_rng(0)
    tm = build_trial_model(asset, pose, settings=settings)
    tm_ref = build_trial_model(asset, pose, settings=REFERENCE_SETTINGS)
    seeds = antipodal_seeds(tm_ref, asset, 16, rng)
    if len(seeds) == 0:
      print(f"{category}: no seed grasps; skipped", flush=True)
      skipped.append(f"{config}:{category} (no seeds)")
      continue
    print(f"{config} {category}: {len(seeds)} seeds, {len(asset.pieces)} pieces; compiling ...",
          flush=True)
    timed = args.grasps or args.batch
    per = math.ceil(timed / len(seeds))
    actions, _ = perturb(seeds, per, rng)
    actions = actions[:timed].astype(np.float32)
    if args.backend == "warp":
      from dggn_jax.sim.warp import CONTACTS_PER_GRASP, WarpLabeller
      labeller = WarpLabeller(tm, args.batch, args.contacts_per_grasp or CONTACTS_PER_GRASP)
    else:
      labeller = BatchLabeller(make_mjx_trial(tm), args.batch, devices)
    t0 = time.perf_counter()
    res = labeller(actions)
    compile_s = time.perf_counter() - t0
    times = []
    for _ in range(args.repeats):
      t0 = time.perf_counter()
      res = labeller(actions)
      times.append(time.perf_counter() - t0)
    mjx_rate = timed / statistics.median(times)
    if args.group and config == "label" and args.backend == "warp":
      members.append((category, tm, asset, actions[:args.group], res["success"][:args.group]))
    if args.backend == "warp":
      phases = labeller.log[-1]["simulated"]
      pool = {k: labeller.log[-1][k] for k in ("batched", "peak_contacts", "pool_slots")}
    else:
      phases = labeller._staged.log[-1]["simulated"] if labeller._staged else None  # early_exit
      pool = None
    print(f"{config} {category}: compile+first call {compile_s:.1f} s, MJX {mjx_rate:.1f} grasps/s "
          f"({timed} grasps at batch {args.batch}); C MuJoCo reference and agreement next ...", flush=True)

    half = max(1, args.agree // 2)
    near, _ = perturb(seeds, math.ceil(half / len(seeds)), rng, pos_std=0.01, rot_std=math.radians(5))
    far, _ = perturb(seeds, math.ceil(half / len(seeds)), rng)
    sample = np.concatenate([near[:half], far[:half]]).astype(np.float32)
    mjx_lab = labeller(sample)["success"]  # same compiled batch (padded): no second compile
    warp_memory = {}
    if args.backend == "warp":
      warp_memory["before_close"] = _warp_memory()
      labeller.close()  # its graphs and staging buffers, before the next object's (sim.warp.release_warp_graphs)
      warp_memory["after_close"] = _warp_memory()
    # C MuJoCo on one warm pool of both models (worker start-up timed apart): the reference
    # settings on the agreement sample (the labels' ground truth), and the labelling settings on
    # grasps drawn from the very actions MJX was timed on (the speed peer: same work, same settings).
    n_cpu = args.cpu_grasps or 200 * cores
    c_actions = actions[rng.choice(len(actions), n_cpu, replace=n_cpu > len(actions))]
    with ReferencePool([tm_ref, tm], cores) as c_pool:
      c_startup = c_pool.startup_s
      t0 = time.perf_counter()
      ref = c_pool(sample, 0)
      c_ref_rate = len(sample) / (time.perf_counter() - t0)
      t0 = time.perf_counter()
      c_fast = c_pool(c_actions, 1)
      c_rate = n_cpu / (time.perf_counter() - t0)
      c_sample = c_pool(sample, 1)["success"]
    agree = mjx_lab == ref["success"]
    agree_c = c_sample == ref["success"]
    row = {
        "config": config, "settings": settings.to_dict(), "category": category, "object": asset.name, "pieces": len(asset.pieces),
        "piece_vertices": [len(p) for p in asset.pieces], "batch": args.batch, "timed_grasps": timed,
        "backend": args.backend, "warp_contact_pool": pool, "mjx_compile_s": compile_s, "mjx_grasps_per_phase": phases, "mjx_run_s": times, "mjx_grasps_per_s": mjx_rate,
        "mjx_success_rate": float(np.mean(res["success"])),
        "mjx_invalid_rate": float(1 - np.mean(res["valid"])),
        "mjx_in_collision_rate": float(np.mean(res["in_collision"])),
        "c_all_cores_grasps_per_s": c_rate, "c_timed_grasps": n_cpu,
        "c_success_rate": float(np.mean(c_fast["success"])), "c_pool_startup_s": c_startup,
        "c_reference_all_cores_grasps_per_s": c_ref_rate,
        "speedup_vs_c_all_cores": mjx_rate / c_rate,
        "agreement_sample": len(sample), "agreement": float(agree.mean()),
        "agreement_near": float(agree[:half].mean()), "agreement_appendix": float(agree[half:].mean()),
        "reference_success_rate_near": float(ref["success"][:half].mean()),
        "reference_success_rate_appendix": float(ref["success"][half:].mean()),
        "c_label_settings_vs_reference_agreement": float(agree_c.mean()),
        "warp_gpu_memory": warp_memory or None,
    }
    rows.append(row)
    print(json.dumps(row), flush=True)
    write(rows, complete=False)
  if members:
    group = group_run(members, args)
    print("group", json.dumps(group), flush=True)
  write(rows, complete=True)
  return 0


def _warp_memory() -> dict | None:
  """Bytes Warp's memory pool holds on the GPU now and at most so far, and the card's free bytes
  (None on Warp's CPU device): before and after a labeller's close, it shows what closing frees."""
  import warp as wp
  dev = wp.get_device()
  if not dev.is_cuda:
    return None
  wp.synchronize_device(dev)
  return {"mempool_used": int(wp.get_mempool_used_mem_current(dev)),
          "mempool_high": int(wp.get_mempool_used_mem_high(dev)), "device_free": int(dev.free_memory)}


def group_run(members: list, args) -> dict:
  """The objects' grasps on one WarpGroupLabeller: compile + first call, steady rate (median of
  ``args.repeats``), and label equality with each object's own labeller on the same grasps."""
  from dggn_jax.sim.warp import WarpGroupLabeller
  cats, tms, assets, acts, own = zip(*members)
  t0 = time.perf_counter()
  lab = WarpGroupLabeller(list(tms), list(assets), args.batch)
  res = lab(list(range(len(acts))), list(acts))
  first = time.perf_counter() - t0
  times = []
  for _ in range(args.repeats):
    t0 = time.perf_counter()
    res = lab(list(range(len(acts))), list(acts))
    times.append(time.perf_counter() - t0)
  n = sum(len(a) for a in acts)
  lab.close()
  equal = [float(np.mean(r["success"] == o)) for r, o in zip(res, own)]
  return {"objects": list(cats), "grasps_per_object": args.group, "grasps": n, "batch": args.batch,
          "group_object_geoms": len(lab._tm.object_geoms), "compile_and_first_call_s": first,
          "run_s": times, "grasps_per_s": n / statistics.median(times),
          "labels_equal_to_per_object": dict(zip(cats, equal)), "simulated": lab.log[-1]["simulated"],
          "peak_contacts": lab.log[-1]["peak_contacts"]}


if __name__ == "__main__":
  raise SystemExit(main())
