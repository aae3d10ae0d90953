"""Data-parallel scaling: training (samples/s) and labelling (grasps/s) on 1, 2, 4 (8) devices.

One child process per device count N (``--devices 1 2 4``), each with the same batch PER DEVICE, so
the global batch is per-device x N. Figures, per training stage (shape, dggn, baseline: see
bench_train.py) and for labelling (batched MJX trials of a box, ``sim.label.BatchLabeller``):

  rate        samples/s (train: global batch / median step time) or grasps/s (label)
  speedup     rate_N / rate_1
  efficiency  (rate_N / N) / rate_1: 1.0 is perfect data-parallel scaling of one step
  agreement   every child also runs the same GLOBAL batch (per-device x max N) for the same K steps
              from the same seed and data; max |loss_N - loss_1| (and grad/param norms) over those
              steps, and for labelling the labels of one fixed action set: identical or not, and
              how many differ. The optimizer is plain SGD by default: Adam's first steps are
              lr * sign(g), which turns round-off in tiny gradients into lr-sized differences.

Devices: with at least max N accelerators, child N uses jax.devices()[:N] (mode "real_devices").
Otherwise each child is started with XLA_FLAGS=--xla_force_host_platform_device_count=N and
JAX_PLATFORMS=cpu (mode "forced_cpu_devices"): the N devices share the same CPU cores, so the
rates and efficiencies show nothing about speed; that run checks CORRECTNESS only (1 vs N agree).

  python benchmarks/bench_scaling.py --devices 1 2 4 --out benchmarks/results/scaling_cpu.json
  python benchmarks/bench_scaling.py --mode gpu --devices 1 2 4 8 \\
      --out benchmarks/results/scaling_h100x8.json          # one multi-GPU host

A child that fails is kept in the JSON with its return code and the tail of its stderr.
"""

from __future__ import annotations

import argparse
import dataclasses
import hashlib
import json
import math
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_train import model_config, train_config  # noqa: E402 - the same models as bench_train

STAGES = ("shape", "dggn", "baseline")
PRESETS = {  # per-device batches; label_seeds: antipodal seeds of the box the actions perturb
    "cpu": dict(image=32, per_device_batch=2, steps=3, scenes=4, grasps=8, label_batch=8,
                label_seeds=4, label_repeats=2, settings="small"),
    "gpu": dict(image=128, per_device_batch=64, steps=10, scenes=16, grasps=64, label_batch=4096,
                label_seeds=16, label_repeats=3, settings="label"),
}
SMALL_SETTINGS = dict(iterations=10, ls_iterations=10, close_time=0.15, lift_time=0.25, hold_time=0.05)
LABEL_FIELDS = ("success", "valid", "in_collision")
FORCED_NOTE = "correctness only: N forced CPU devices share the same cores"


def _log(*a):
  print(*a, file=sys.stderr, flush=True)


def _sha(*arrays) -> str:
  h = hashlib.sha256()
  for a in arrays:
    h.update(np.ascontiguousarray(a).tobytes())
  return h.hexdigest()[:16]


def _train_run(c: dict, stage: str, batch: int, data, views, mesh) -> dict:
  """Compile the real train step at global ``batch``, run 1 + K steps; times and per-step metrics."""
  import jax
  from jax.sharding import NamedSharding, PartitionSpec as P
  from dggn_jax.models import build
  from dggn_jax.train import loop, steps
  model_cfg = model_config(stage, c["image"], c["dtype"], c["impl"])
  cfg = train_config(stage, batch)
  cfg = dataclasses.replace(cfg, optimizer=c["optimizer"], learning_rate=c["lr"] or cfg.learning_rate)
  graphdef, params = build(model_cfg, cfg.seed)
  tx = steps.make_optimizer(cfg, params, loop.trainable_part(model_cfg, cfg))
  state = jax.device_put(steps.init_state(params, tx), NamedSharding(mesh, P()))
  sample, inputs = loop.make_sampler(data, cfg, "train", batch, views)
  inputs = jax.device_put(inputs, NamedSharding(mesh, P()))
  step = steps.make_train_step(graphdef, model_cfg, cfg, tx, sample, mesh)
  key = jax.random.PRNGKey(cfg.seed)
  t0 = time.perf_counter()
  compiled = step.lower(state, key, inputs).compile()
  t1 = time.perf_counter()
  out = {"global_batch": batch, "compile_s": round(t1 - t0, 3), "loss": [], "grad_norm": [], "param_norm": []}
  times = []
  for i in range(1 + c["steps"]):  # step 0: the first run of the executable, untimed
    t0 = time.perf_counter()
    state, m = compiled(state, key, inputs)
    m = jax.device_get(jax.block_until_ready(m))
    if i:
      times.append(time.perf_counter() - t0)
    else:
      out["first_step_s"] = round(time.perf_counter() - t0, 3)
    for k in ("loss", "grad_norm", "param_norm"):
      out[k].append(float(m[k]))
  med = statistics.median(times)
  out.update(step_times_ms=[round(t * 1e3, 3) for t in times], step_median_ms=med * 1e3,
             samples_per_s=batch / med)
  return out


def _train_child(c: dict, devices) -> dict:
  import jax
  from jax.sharding import NamedSharding, PartitionSpec as P
  from dggn_jax.rig import DEFAULT_GRID
  from dggn_jax.train import steps
  from dggn_jax.train.synthetic import make_synthetic
  n, mesh = len(devices), steps.data_mesh(devices)
  data = make_synthetic(num_scenes=c["scenes"], grasps_per_scene=c["grasps"], size=c["image"], seed=0,
                        grid=DEFAULT_GRID)
  views = jax.device_put(data.views, NamedSharding(mesh, P()))
  out = {"data_hash": _sha(np.asarray(data.views.rgb), np.asarray(data.views.depth),
                           np.asarray(data.train_grasps.action), np.asarray(data.train_grasps.label))}
  for stage in c["stages"]:
    try:
      timed = _train_run(c, stage, c["per_device_batch"] * n, data, views, mesh)
      fixed = timed if timed["global_batch"] == c["fixed_batch"] else _train_run(
          c, stage, c["fixed_batch"], data, views, mesh)
      out[stage] = {"timed": timed, "fixed": fixed}
      _log(f"[N={n}] {stage}: compile {timed['compile_s']:.1f} s, {timed['step_median_ms']:.1f} ms/step, "
           f"{timed['samples_per_s']:.1f} samples/s; fixed-batch losses {fixed['loss']}")
    except Exception as e:  # noqa: BLE001 - reported, the other stages still run
      import traceback
      traceback.print_exc()
      out[stage] = {"error": f"{type(e).__name__}: {e}"[:2000]}
  return out


def _label_child(c: dict, devices) -> dict:
  from dggn_jax.scene import ObjectPose
  from dggn_jax.sim.label import BatchLabeller
  from dggn_jax.sim.model import build_trial_model
  from dggn_jax.sim.primitives import box_asset
  from dggn_jax.sim.seeds import antipodal_seeds, perturb
  from dggn_jax.sim.settings import LABEL_SETTINGS, TrialSettings
  from dggn_jax.sim.trial import make_mjx_trial
  settings = LABEL_SETTINGS if c["settings"] == "label" else TrialSettings(**SMALL_SETTINGS)
  asset, rng = box_asset(size=(0.05, 0.08, 0.12)), np.random.default_rng(0)
  tm = build_trial_model(asset, ObjectPose((0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0)), settings=settings)
  seeds = antipodal_seeds(tm, asset, c["label_seeds"], rng)
  total = c["label_batch"] * c["max_devices"]  # the fixed action set: same on every N
  half, per = total // 2, math.ceil(total / 2 / len(seeds))  # half near the seeds (successes), half
  near, _ = perturb(seeds, per, rng, pos_std=0.01, rot_std=math.radians(5))  # the appendix's noise
  far, _ = perturb(seeds, per, rng)
  actions = np.concatenate([near[:half], far[:total - half]]).astype(np.float32)
  batch = c["label_batch"] * len(devices)
  labeller = BatchLabeller(make_mjx_trial(tm), batch, devices)
  t0 = time.perf_counter()
  res = labeller(actions)
  first = time.perf_counter() - t0
  times = []
  for _ in range(c["label_repeats"]):
    t0 = time.perf_counter()
    again = labeller(actions)
    times.append(time.perf_counter() - t0)
    assert all(np.array_equal(again[k], res[k]) for k in LABEL_FIELDS), "labels changed between calls"
  med = statistics.median(times)
  _log(f"[N={len(devices)}] label: first call {first:.1f} s, {len(actions) / med:.1f} grasps/s")
  return {"batch": batch, "num_actions": len(actions), "first_call_s": round(first, 3),
          "run_s": [round(t, 4) for t in times], "grasps_per_s": len(actions) / med,
          "settings": settings.to_dict(), "actions_hash": _sha(actions),
          "labels_hash": _sha(*[np.asarray(res[k], bool) for k in LABEL_FIELDS]),
          "success_rate": float(np.mean(res["success"])),
          "packed": {k: np.packbits(np.asarray(res[k], bool)).tobytes().hex() for k in LABEL_FIELDS}}


def child(c: dict) -> int:
  import jax
  n = c["n"]
  devices = jax.devices()[:n]
  if len(devices) != n:
    raise SystemExit(f"asked for {n} devices, JAX has {len(jax.devices())}: {jax.devices()}")
  out = {"n": n, "platform": devices[0].platform, "device_kinds": [d.device_kind for d in devices],
         "jax_version": jax.__version__, "loadavg": [round(x, 2) for x in os.getloadavg()]}
  t0 = time.perf_counter()
  out["train"] = _train_child(c, devices) if c["stages"] else {}
  if c["label"]:
    try:
      out["label"] = _label_child(c, devices)
    except Exception as e:  # noqa: BLE001
      import traceback
      traceback.print_exc()
      out["label"] = {"error": f"{type(e).__name__}: {e}"[:2000]}
  out["seconds"] = round(time.perf_counter() - t0, 1)
  print("RESULT " + json.dumps(out), flush=True)
  return 0


def _probe() -> tuple[str, int]:
  """(platform, device count) of a plain JAX in a throwaway process (this one never starts JAX)."""
  code = "import jax; d = jax.devices(); print(d[0].platform, len(d))"
  p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
  return (p.stdout.split()[-2], int(p.stdout.split()[-1])) if p.returncode == 0 else ("cpu", 1)


def _env(n: int, forced: bool) -> dict:
  env = dict(os.environ)
  if forced:
    flags = [f for f in env.get("XLA_FLAGS", "").split() if "xla_force_host_platform_device_count" not in f]
    env.update(XLA_FLAGS=" ".join(flags + [f"--xla_force_host_platform_device_count={n}"]),
               JAX_PLATFORMS="cpu")
  return env


def _spawn(c: dict, forced: bool, timeout: float) -> dict:
  t0 = time.perf_counter()
  try:
    p = subprocess.run([sys.executable, __file__, "--child", json.dumps(c)], env=_env(c["n"], forced),
                       capture_output=True, text=True, timeout=timeout)
    rc, stdout, stderr = p.returncode, p.stdout, p.stderr
  except subprocess.TimeoutExpired as e:
    rc, stdout, stderr = "timeout", e.stdout or "", (e.stderr or "") + f"\n[timed out after {timeout} s]"
    stdout, stderr = [s.decode() if isinstance(s, bytes) else s for s in (stdout, stderr)]
  lines = [ln for ln in stdout.splitlines() if ln.startswith("RESULT ")]
  if rc == 0 and lines:
    return dict(json.loads(lines[-1][7:]), wall_s=round(time.perf_counter() - t0, 1))
  return {"n": c["n"], "error": f"child exited with {rc}", "stderr_tail": stderr[-4000:],
          "wall_s": round(time.perf_counter() - t0, 1)}


def _section(children: dict, get) -> tuple[dict, dict]:
  """({N: run}, {N: error}) of one section (a stage, or labelling); a failed child fails them all."""
  runs, errors = {}, {}
  for n, ch in children.items():
    r = ch if "error" in ch else (get(ch) or {"error": "not run"})
    if "error" in r:
      errors[str(n)] = r["error"]
    else:
      runs[n] = r
  return runs, errors


def _by_devices(runs: dict, rate: str, keys: tuple) -> dict:
  """The figures of each N plus speedup = rate_N / rate_1 and efficiency = speedup / N."""
  base = runs[1][rate] if 1 in runs else None
  return {str(n): dict({k: r[k] for k in keys}, speedup=r[rate] / base if base else None,
                       efficiency=r[rate] / base / n if base else None) for n, r in runs.items()}


def summarise(children: dict, c: dict) -> dict:
  out = {"train": {}, "failed_children": [n for n, ch in children.items() if "error" in ch]}
  for stage in c["stages"]:
    runs, errors = _section(children, lambda ch: ch["train"].get(stage))
    timed = {n: r["timed"] for n, r in runs.items()}
    s = out["train"][stage] = {
        "per_device_batch": c["per_device_batch"], "fixed_global_batch": c["fixed_batch"], "errors": errors,
        "by_devices": _by_devices(timed, "samples_per_s", ("global_batch", "compile_s", "step_median_ms",
                                                           "samples_per_s", "loss"))}
    if 1 not in runs:
      continue
    f1 = runs[1]["fixed"]
    rel = lambda f, k: max(abs(a - b) / max(abs(b), 1e-30) for a, b in zip(f[k], f1[k]))  # noqa: E731
    s["agreement"] = {str(n): {
        "max_abs_loss_diff": max(abs(a - b) for a, b in zip(r["fixed"]["loss"], f1["loss"])),
        "max_rel_grad_norm_diff": rel(r["fixed"], "grad_norm"),
        "max_rel_param_norm_diff": rel(r["fixed"], "param_norm"),
        "same_data": children[n]["train"]["data_hash"] == children[1]["train"]["data_hash"]}
        for n, r in runs.items() if n != 1}
    s["fixed_losses_1"], s["fixed_loss_change_1"] = f1["loss"], f1["loss"][-1] - f1["loss"][0]
    s["max_abs_loss_diff"] = max([a["max_abs_loss_diff"] for a in s["agreement"].values()], default=0.0)
    s["losses_agree"] = s["max_abs_loss_diff"] <= c["loss_tol"] * max(1.0, *map(abs, f1["loss"]))
  if not c["label"]:
    return out
  runs, errors = _section(children, lambda ch: ch.get("label"))
  lab = out["label"] = {
      "per_device_batch": c["label_batch"], "errors": errors,
      "by_devices": _by_devices(runs, "grasps_per_s", ("batch", "num_actions", "first_call_s", "grasps_per_s",
                                                       "success_rate", "labels_hash"))}
  if 1 in runs:
    l1 = runs[1]
    bits = lambda l, k: np.unpackbits(np.frombuffer(bytes.fromhex(l["packed"][k]), np.uint8))[:l["num_actions"]]  # noqa: E731
    lab["settings"], lab["comparison"] = l1["settings"], {str(n): {
        "same_actions": l["actions_hash"] == l1["actions_hash"],
        "labels_identical": l["labels_hash"] == l1["labels_hash"],
        "differing": {k: int(np.sum(bits(l, k) != bits(l1, k))) for k in LABEL_FIELDS}}
        for n, l in runs.items() if n != 1}
    lab["labels_identical"] = all(v["labels_identical"] for v in lab["comparison"].values())
  return out


def _table(summary: dict, forced: bool) -> str:
  f = lambda x, p=2: "-" if x is None else f"{x:.{p}f}"  # noqa: E731
  rows = [f"{'stage':9} {'N':>2} {'batch':>6} {'step ms':>9} {'rate/s':>9} {'speedup':>7} {'eff':>5}  agreement vs N=1"]
  for stage, s in summary["train"].items():
    for n, r in s["by_devices"].items():
      a = s.get("agreement", {}).get(n)
      agree = f"max|dloss| {a['max_abs_loss_diff']:.2e} (B={s['fixed_global_batch']})" if a else ""
      rows.append(f"{stage:9} {n:>2} {r['global_batch']:>6} {f(r['step_median_ms'], 1):>9} "
                  f"{f(r['samples_per_s']):>9} {f(r['speedup']):>7} {f(r['efficiency']):>5}  {agree}")
    for n, e in s["errors"].items():
      rows.append(f"{stage:9} {n:>2} FAILED: {e[:100]}")
  lab = summary.get("label") or {}
  for n, r in lab.get("by_devices", {}).items():
    cmp = lab.get("comparison", {}).get(n)
    agree = (f"labels {'identical' if cmp['labels_identical'] else 'DIFFER'} "
             f"({sum(cmp['differing'].values())} differ of {r['num_actions']})") if cmp else ""
    rows.append(f"{'label':9} {n:>2} {r['batch']:>6} {'':>9} {f(r['grasps_per_s']):>9} "
                f"{f(r['speedup']):>7} {f(r['efficiency']):>5}  {agree}")
  for n, e in lab.get("errors", {}).items():
    rows.append(f"{'label':9} {n:>2} FAILED: {e[:100]}")
  for n in summary["failed_children"]:
    rows.append(f"N={n}: child FAILED (stderr tail in the JSON)")
  if forced:
    rows.append(f"rates: {FORCED_NOTE}")
  return "\n".join(rows)


def parse(argv=None):
  ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
  ap.add_argument("--devices", type=int, nargs="+", default=[1, 2, 4], help="device counts (default 1 2 4)")
  ap.add_argument("--out", default=None,
                  help="JSON path, rewritten atomically after every child (default "
                       "benchmarks/results/scaling_<mode>.json)")
  ap.add_argument("--mode", choices=tuple(PRESETS), default=None,
                  help="size defaults (default: gpu if JAX sees a GPU, else cpu)")
  ap.add_argument("--platform", choices=("auto", "real", "forced_cpu"), default="auto",
                  help="real: jax.devices()[:N]; forced_cpu: N forced host devices; auto: real if there "
                       "are max(--devices) non-CPU devices")
  ap.add_argument("--stages", nargs="*", choices=STAGES, default=list(STAGES),
                  help="training stages (none: labelling only)")
  ap.add_argument("--label", action=argparse.BooleanOptionalAction, default=True, help="labelling too")
  ap.add_argument("--per-device-batch", type=int, default=None, help="training (cpu 2, gpu 64)")
  ap.add_argument("--label-batch", type=int, default=None, help="labelling, per device (cpu 8, gpu 4096)")
  ap.add_argument("--steps", type=int, default=None, help="timed train steps after the first (cpu 3, gpu 10)")
  ap.add_argument("--image", type=int, default=None, help="image size (cpu 32, gpu 128)")
  ap.add_argument("--optimizer", choices=("sgd", "adam"), default="sgd")
  ap.add_argument("--lr", type=float, default=1e-2,
                  help="learning rate (0: the stage's own); large enough that SGD moves the loss")
  ap.add_argument("--dtype", choices=("float32", "bfloat16"), default="float32")
  ap.add_argument("--impl", choices=("xla", "pallas"), default="xla", help="projector implementation")
  ap.add_argument("--loss-tol", type=float, default=1e-5, help="losses agree: max|dloss| <= tol * max(1, |loss|)")
  ap.add_argument("--child-timeout", type=float, default=1800.0)
  ap.add_argument("--child", default=None, help=argparse.SUPPRESS)
  return ap.parse_args(argv)


def main(argv=None) -> int:
  args = parse(argv)
  if args.child:
    return child(json.loads(args.child))
  from dggn_jax.io import atomic_write_json  # tmp file + os.replace; imports no JAX
  t_start = time.perf_counter()
  args.devices = sorted(set([1] + args.devices))  # N=1 is the reference
  plat, count = _probe()
  forced = args.platform == "forced_cpu" or (args.platform == "auto" and (plat == "cpu" or count < max(args.devices)))
  if args.platform == "real" and count < max(args.devices):
    raise SystemExit(f"--platform real: {count} {plat} devices, asked for {max(args.devices)}")
  preset = args.mode or ("gpu" if plat == "gpu" else "cpu")
  c = dict(PRESETS[preset], stages=args.stages, label=args.label, optimizer=args.optimizer, lr=args.lr,
           dtype=args.dtype, impl=args.impl, loss_tol=args.loss_tol, max_devices=max(args.devices))
  for k in ("per_device_batch", "label_batch", "steps", "image"):
    if getattr(args, k) is not None:
      c[k] = getattr(args, k)
  c["fixed_batch"] = c["per_device_batch"] * c["max_devices"]
  args.out = args.out or str(Path(__file__).resolve().parent / "results" / f"scaling_{preset}.json")
  result = {"benchmark": "scaling", "mode": "forced_cpu_devices" if forced else "real_devices",
            "note": FORCED_NOTE if forced else f"{count} x {plat} devices of one host",
            "preset": preset, "probe": {"platform": plat, "devices": count}, "host_cpu_count": os.cpu_count(),
            "argv": sys.argv[1:], "config": c, "children": {}}
  _log(f"{result['mode']} ({count} {plat} devices seen), preset {preset}, N = {args.devices} -> {args.out}")
  children = {}
  for n in args.devices:
    _log(f"[N={n}] child starting ...")
    children[n] = _spawn(dict(c, n=n), forced, args.child_timeout)
    if "error" in children[n]:
      _log(f"[N={n}] FAILED: {children[n]['error']}\n{children[n]['stderr_tail'][-1500:]}")
    result["children"] = {str(k): v for k, v in children.items()}
    result["summary"] = summarise(children, c)
    result["elapsed_s"] = round(time.perf_counter() - t_start, 1)
    atomic_write_json(args.out, result)  # after every child: a killed run keeps what it measured
  print(_table(result["summary"], forced))
  print(f"wrote {args.out} ({result['elapsed_s']:.0f} s)")
  return 0


if __name__ == "__main__":
  sys.exit(main())
