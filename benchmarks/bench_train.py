"""Training throughput of both stages (samples/s), compile time apart, and the paper's schedule.

The paper's whole schedule is 400K iterations x batch 4 for the shape network plus 200K x 4 for
the outcome network: 1.6M + 0.8M = 2.4M samples. The target is that schedule in under 10 minutes
on one H100. This script times the real jitted train steps (``train.steps.make_train_step`` with
the samplers and trainable groups of ``train.loop``) on synthetic data of the real schema
(``train.synthetic.make_synthetic`` rendered at the image size under test) and projects the
schedule's wall time: 1.6M samples at the shape stage's rate + 0.8M at DGGN's outcome rate.

Configurations ("stage" below):
  shape      DGGN's shape network: 4 views per scene, the projector in the loss (paper Eq. 2)
  dggn       DGGN's outcome stage: frozen shape network + the local 48 x 48 projection
  baseline   the baseline CNN's outcome stage (no shape network, no projector)
each at several batch sizes, float32 / bfloat16 (ModelConfig.dtype) and, for the two stages that
use the projector, projector_impl xla / pallas (pallas on GPU only). The outcome stages draw the
gripper into every image as the default model does (``--pregrasp gripper``); ``--pregrasp scene``
times them without, so two runs give what drawing costs.

Per configuration: lower and compile time and the first step apart from the steady state;
the median of N steps each synchronised with block_until_ready (the headline), the mean of N
steps dispatched back to back and synchronised once (what the training loop sees: it syncs only
every log_every steps), samples/s, XLA's flop count and memory estimate of the step. The input
pipeline: the loop samples each batch on device from device-resident arrays; ``feed=premade``
runs the same step function fed a batch made beforehand (its sampler is the identity), timed in
alternation with the sampled step of the same configuration (same machine load for both), so the
median paired difference is what the on-device sampling costs; the sampler is also timed alone.
Dataset bytes on device are reported, per scene too.

Order and time budget: first every dtype/impl combination at the anchor batch size, then the
premade-batch runs, then the other batch sizes with each stage's fastest combination, then the
rest. A configuration is skipped (and listed under "skipped") once the next one would likely end
past --time-budget; the JSON is rewritten after every configuration, so a killed run keeps all
that it measured.

GPU (one H100; finishes in about --time-budget seconds plus start-up):

  PYTHONPATH=src python benchmarks/bench_train.py --mode gpu --time-budget 200 \\
      --out benchmarks/results/train_h100.json

CPU (a small image size with its matching model; absolute times mean little on CPU):

  PYTHONPATH=src python benchmarks/bench_train.py --mode cpu
  PYTHONPATH=src python benchmarks/bench_train.py --quick        # smoke: seconds, not minutes

Model at image size S: the paper's widths, with as many stride-2 stages as bring S down to 2 x 2
(5 shape/state stages at 128, 4 at 64, 3 at 32); grid, decoder, gripper view and the rest as
ModelConfig has them.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import os
import platform
import sys
import tempfile
import time
import traceback
from pathlib import Path

import numpy as np

SCHEDULE = {"shape_samples": 400_000 * 4, "outcome_samples": 200_000 * 4}
TARGET_S = 600.0
STAGES = ("shape", "dggn", "baseline")
COMBOS = (("float32", "xla"), ("bfloat16", "xla"), ("float32", "pallas"), ("bfloat16", "pallas"))
MODES = {
    "gpu": dict(sizes=[128], batches=[256, 512, 128, 32], anchor=256, scenes=16, grasps=64,
                warmup=3, steps=10, pipelined_steps=10, time_budget=200.0, max_timed_s=8.0),
    "cpu": dict(sizes=[32], batches=[4, 16], anchor=4, scenes=8, grasps=32,
                warmup=0, steps=3, pipelined_steps=0, time_budget=1200.0, max_timed_s=60.0),
    "quick": dict(sizes=[32], batches=[4], anchor=4, scenes=4, grasps=8,
                  warmup=0, steps=2, pipelined_steps=0, time_budget=600.0, max_timed_s=20.0),
}


def _log(*a):
  print(*a, flush=True)


def _ints(s: str) -> list[int]:
  return [int(x) for x in s.split(",") if x]


def _strs(s: str) -> list[str]:
  return [x for x in s.split(",") if x]


# --------------------------------------------------------------------------------------------------
# Models and data
# --------------------------------------------------------------------------------------------------


def _widths(size: int, default: tuple[int, ...]) -> tuple[int, ...]:
  """The paper's encoder widths with log2(size) - 2 stride-2 stages (the last map is 2 x 2)."""
  n = int(round(math.log2(size))) - 2
  if 2 ** (n + 2) != size or n < 1:
    raise ValueError(f"image size must be a power of two >= 8, got {size}")
  return tuple(default[:n]) if n <= len(default) else tuple(default) + (default[-1],) * (n - len(default))


def model_config(stage: str, size: int, dtype: str, impl: str, pregrasp: str | None = None):
  """The benchmark's model at image size ``size``; ``pregrasp`` defaults to the model's default."""
  from dggn_jax.models import ModelConfig
  base = ModelConfig()
  return ModelConfig(use_geometry=stage != "baseline", image_size=size,
                     shape_widths=_widths(size, base.shape_widths),
                     state_widths=_widths(size, base.state_widths), dtype=dtype,
                     projector_impl=impl if stage != "baseline" else "xla",
                     pregrasp=pregrasp or base.pregrasp)  # the shape stage does not use it


def train_config(stage: str, batch: int):
  from dggn_jax.train import TrainConfig
  if stage == "shape":
    return TrainConfig(stage="shape", batch_size=batch, learning_rate=1e-5)
  return TrainConfig(stage="outcome", batch_size=batch, learning_rate=3e-6 if stage == "dggn" else 1e-5)


def _nbytes(tree) -> int:
  import jax
  return int(sum(x.nbytes for x in jax.tree.leaves(tree) if hasattr(x, "nbytes")))


class DataCache:
  """Synthetic StageData per image size, made once and put on the devices like train_stage does."""

  def __init__(self, scenes: int, grasps: int):
    self.scenes, self.grasps, self.cache, self.info = scenes, grasps, {}, {}

  def get(self, size: int):
    if size not in self.cache:
      import jax
      from jax.sharding import NamedSharding, PartitionSpec as P
      from dggn_jax.rig import DEFAULT_GRID
      from dggn_jax.train import steps
      from dggn_jax.train.synthetic import make_synthetic
      t0 = time.perf_counter()
      data = make_synthetic(num_scenes=self.scenes, grasps_per_scene=self.grasps, size=size, seed=0,
                            grid=DEFAULT_GRID)
      views = jax.block_until_ready(jax.device_put(data.views, NamedSharding(steps.data_mesh(), P())))
      v_bytes = _nbytes(views)
      g_bytes = _nbytes(data.train_grasps) + _nbytes(data.val_grasps)
      n_grasps = int(data.train_grasps.label.shape[0] + data.val_grasps.label.shape[0])
      self.info[size] = {
          "num_scenes": self.scenes, "views_per_scene": int(views.rgb.shape[1]), "image_size": size,
          "num_grasps": n_grasps, "views_bytes": v_bytes, "grasps_bytes": g_bytes,
          "bytes_per_scene": v_bytes / self.scenes, "bytes_per_grasp": g_bytes / max(n_grasps, 1),
          "per_array_bytes": {k: _nbytes(getattr(views, k))
                              for k in ("rgb", "depth", "mask", "view", "projection")},
          "make_s": round(time.perf_counter() - t0, 2)}
      _log(f"data {size}x{size}: {self.scenes} scenes x {views.rgb.shape[1]} views, "
           f"{v_bytes / 2**20:.1f} MiB of views + {g_bytes / 2**10:.1f} KiB of grasps on device "
           f"({self.info[size]['make_s']} s)")
      self.cache[size] = (data, views)
    return self.cache[size]


# --------------------------------------------------------------------------------------------------
# One configuration
# --------------------------------------------------------------------------------------------------


def _cost(compiled) -> dict:
  out = {}
  try:
    ca = compiled.cost_analysis()
    ca = ca[0] if isinstance(ca, (list, tuple)) else ca
    if ca and "flops" in ca:
      out["xla_flops_per_step"] = float(ca["flops"])
  except Exception:  # noqa: BLE001 - optional information
    pass
  try:
    ma = compiled.memory_analysis()
    if ma is not None:
      out["xla_memory_bytes"] = {k: int(getattr(ma, k)) for k in (
          "argument_size_in_bytes", "output_size_in_bytes", "temp_size_in_bytes",
          "generated_code_size_in_bytes") if hasattr(ma, k)}
  except Exception:  # noqa: BLE001
    pass
  return out


class Runner:
  """One compiled train step (the real ``make_train_step``) with its state, ready to be timed."""

  def __init__(self, c: dict, cache: DataCache, premade: bool):
    import jax
    from jax.sharding import NamedSharding, PartitionSpec as P
    from dggn_jax.models import build, parameter_count
    from dggn_jax.train import loop, steps

    stage, size, batch = c["stage"], c["size"], c["batch"]
    model_cfg = model_config(stage, size, c["dtype"], c["impl"], c["pregrasp"])
    cfg = train_config(stage, batch)
    data, views = cache.get(size)
    mesh = steps.data_mesh()
    if batch % mesh.devices.size:
      raise ValueError(f"batch {batch} is not a multiple of the {mesh.devices.size} devices")
    graphdef, params = build(model_cfg, cfg.seed)
    tx = steps.make_optimizer(cfg, params, loop.trainable_part(model_cfg, cfg))
    self.state = jax.device_put(steps.init_state(params, tx), NamedSharding(mesh, P()))
    self.batch = batch
    self.info = {"params": parameter_count(params)}
    sampler, inputs = loop.make_sampler(data, cfg, "train", batch, views)  # the training loop's own sampler
    inputs = jax.device_put(inputs, NamedSharding(mesh, P()))
    self.key = jax.random.PRNGKey(cfg.seed)
    if premade:
      sample = jax.jit(sampler)
      t0 = time.perf_counter()
      feed = jax.block_until_ready(sample(self.key, inputs))
      self.info["sampler_compile_s"] = round(time.perf_counter() - t0, 3)
      times = []
      for i in range(10):
        t0 = time.perf_counter()
        jax.block_until_ready(sample(jax.random.fold_in(self.key, i + 1), inputs))
        times.append(time.perf_counter() - t0)
      self.info["sampler_alone_median_ms"] = float(np.median(times) * 1e3)
      self.info["batch_bytes"] = _nbytes(feed)
      sample_fn = lambda _key, b: b  # noqa: E731 - the same step, fed the pre-made batch
      self.data = feed
    else:
      sample_fn, self.data = sampler, inputs
    step = steps.make_train_step(graphdef, model_cfg, cfg, tx, sample_fn, mesh)
    t0 = time.perf_counter()
    lowered = step.lower(self.state, self.key, self.data)
    t1 = time.perf_counter()
    self.compiled = lowered.compile()
    t2 = time.perf_counter()
    self.loss_first = self.step()
    t3 = time.perf_counter()
    self.info.update(lower_s=round(t1 - t0, 3), compile_s=round(t2 - t1, 3),
                     first_step_s=round(t3 - t2, 3), compile_total_s=round(t3 - t0, 3),
                     **_cost(self.compiled))

  def step(self, n: int = 1, sync: bool = True):
    """Run ``n`` steps back to back; with ``sync``, wait for the last and return its loss."""
    import jax
    m = None
    for _ in range(n):
      self.state, m = self.compiled(self.state, self.key, self.data)
    return float(jax.block_until_ready(m["loss"])) if sync else None

  def timed(self, seconds_cap: float, steps: int) -> list[float]:
    times, t_start = [], time.perf_counter()
    for i in range(steps):
      t0 = time.perf_counter()
      self.step()
      times.append(time.perf_counter() - t0)
      if i >= 2 and time.perf_counter() - t_start > seconds_cap:
        break
    return times


def _stats(times: list[float], batch: int, prefix: str = "") -> dict:
  med = float(np.median(times))
  return {f"{prefix}timed_steps": len(times), f"{prefix}step_median_ms": med * 1e3,
          f"{prefix}step_min_ms": float(np.min(times)) * 1e3,
          f"{prefix}step_times_ms": [round(t * 1e3, 3) for t in times],
          f"{prefix}samples_per_s": batch / med}


def run_config(c: dict, cache: DataCache, args, keep: dict) -> dict:
  """Compile and time one (stage, size, batch, dtype, impl, feed) configuration.

  ``feed="sampled"``: the training loop's step. ``feed="premade"``: the same step fed a pre-made
  batch, timed alternately with the sampled step of the same configuration (kept in ``keep``
  from its own run, else compiled here), so that both see the same machine load.
  """
  load0 = os.getloadavg()[0]
  c = dict(c, pregrasp=args.pregrasp)
  if c["feed"] == "premade":
    base = dict(c, feed="sampled")
    sampled = keep.pop(_name(base), None) or Runner(base, cache, premade=False)
    r = Runner(c, cache, premade=True)
    for _ in range(args.warmup):
      sampled.step(), r.step()
    ts, tp = [], []
    for i in range(args.steps):  # alternate: sampled, premade, sampled, premade, ...
      ts += sampled.timed(0.0, 1)
      tp += r.timed(0.0, 1)
      if i >= 2 and sum(ts) + sum(tp) > args.max_timed_s:
        break
    res = dict(r.info, **_stats(tp, r.batch), **_stats(ts, r.batch, "sampled_"),
               paired_diff_median_ms=float(np.median(np.subtract(ts, tp))) * 1e3)
    runner = r
  else:
    runner = Runner(c, cache, premade=False)
    for _ in range(args.warmup):
      runner.step()
    res = dict(runner.info, **_stats(runner.timed(args.max_timed_s, args.steps), runner.batch))
    if args.pipelined_steps:
      t0 = time.perf_counter()
      runner.step(args.pipelined_steps)  # back to back, one sync: as the training loop runs
      pipe = (time.perf_counter() - t0) / args.pipelined_steps
      res.update(pipelined_steps=args.pipelined_steps, pipelined_step_ms=pipe * 1e3,
                 pipelined_samples_per_s=runner.batch / pipe)
  loss_last = runner.step()
  res.update(loss_first=runner.loss_first, loss_last=loss_last,
             finite=bool(np.isfinite(runner.loss_first) and np.isfinite(loss_last)),
             loadavg_1min=[round(load0, 2), round(os.getloadavg()[0], 2)])
  if "xla_flops_per_step" in res:
    res["achieved_tflops"] = res["xla_flops_per_step"] / (res["step_median_ms"] / 1e3) / 1e12
  if c["feed"] == "sampled" and _name(dict(c, feed="premade")) in keep.get("_want", ()):
    keep[_name(c)] = runner  # its premade twin comes later: keep the compiled step
  return res


# --------------------------------------------------------------------------------------------------
# The plan: which configurations, in which order
# --------------------------------------------------------------------------------------------------


def _name(c: dict) -> str:
  impl = "-" if c["stage"] == "baseline" else c["impl"]
  return f"{c['stage']}/{c['size']}/b{c['batch']}/{c['dtype']}/{impl}/{c['feed']}"


def _cfg(stage, size, batch, dtype, impl, feed="sampled"):
  return {"stage": stage, "size": size, "batch": batch, "dtype": dtype,
          "impl": "xla" if stage == "baseline" else impl, "feed": feed}


def plan(args, results: dict):
  """Yield configurations in priority order; later tiers read the results of earlier ones."""
  combos = [(d, i) for d, i in COMBOS if d in args.dtypes and i in args.impls]
  seen = set()

  def fresh(c):
    n = _name(c)
    if n in seen:
      return False
    seen.add(n)
    return True

  def stage_combos(stage):
    return [(d, i) for d, i in combos if stage != "baseline" or i == combos[0][1]]

  for size in args.sizes:
    anchor = args.anchor if args.anchor in args.batches else args.batches[0]
    for d, i in combos:  # tier 1: every combination at the anchor batch
      for stage in args.stages:
        if (d, i) in stage_combos(stage) and fresh(c := _cfg(stage, size, anchor, d, i)):
          yield c
    if not args.no_pipeline:  # tier 2: the same step fed a pre-made batch
      for b in (args.pipeline_batches or [anchor]):
        for stage in args.stages:
          if fresh(c := _cfg(stage, size, b, *combos[0], feed="premade")):
            yield c
    for b in args.batches:  # tier 3: other batch sizes, each stage's fastest combination
      for stage in args.stages:
        best = _fastest_combo(results, stage, size) or combos[0]
        if fresh(c := _cfg(stage, size, b, *best)):
          yield c
    for b in args.batches:  # tier 4: the rest
      for d, i in combos:
        for stage in args.stages:
          if (d, i) in stage_combos(stage) and fresh(c := _cfg(stage, size, b, d, i)):
            yield c


def _ok(results):
  return [r for r in results.values() if "samples_per_s" in r and r.get("finite")]


def _fastest_combo(results, stage, size):
  rs = [r for r in _ok(results) if r["stage"] == stage and r["size"] == size and r["feed"] == "sampled"]
  if not rs:
    return None
  best = max(rs, key=lambda r: r["samples_per_s"])
  return best["dtype"], best["impl"]


def _predict(durations: dict, c: dict) -> float:
  """Expected wall time of ``c``: the longest one of its stage and size so far, else the longest."""
  same = [t for (s, z), ts in durations.items() for t in ts if (s, z) == (c["stage"], c["size"])]
  every = [t for ts in durations.values() for t in ts]
  guess = max(same) if same else (max(every) if every else 0.0)
  return guess * (1.5 if c["feed"] == "premade" else 1.0)  # it times two steps alternately


# --------------------------------------------------------------------------------------------------
# Summary: the projected schedule
# --------------------------------------------------------------------------------------------------


def summarise(results: dict) -> dict:
  ok = [r for r in _ok(results) if r["feed"] == "sampled"]
  out = {"schedule": dict(SCHEDULE, total_samples=sum(SCHEDULE.values()), target_s=TARGET_S),
         "by_model_config": [], "pipeline": []}
  groups = sorted({(r["size"], r["dtype"], r["impl"]) for r in ok if r["stage"] != "baseline"})
  for size, dtype, impl in groups:
    pick = lambda st: [r for r in ok if (r["stage"], r["size"], r["dtype"], r["impl"]) ==  # noqa: E731
                       (st, size, dtype, impl)]
    sh, dg = pick("shape"), pick("dggn")
    bl = [r for r in ok if (r["stage"], r["size"], r["dtype"]) == ("baseline", size, dtype)]
    g = {"image_size": size, "dtype": dtype, "projector_impl": impl,
         "samples_per_s": {st: {str(r["batch"]): round(r["samples_per_s"], 2) for r in rs}
                           for st, rs in (("shape", sh), ("dggn", dg), ("baseline", bl)) if rs}}
    if sh and dg:
      for key, label in (("samples_per_s", "synced"), ("pipelined_samples_per_s", "pipelined")):
        if not all(key in r for r in sh + dg):
          continue
        bs, bd = max(sh, key=lambda r: r[key]), max(dg, key=lambda r: r[key])
        wall = SCHEDULE["shape_samples"] / bs[key] + SCHEDULE["outcome_samples"] / bd[key]
        compile_s = bs["compile_total_s"] + bd["compile_total_s"]
        g[f"projection_{label}"] = {
            "shape_batch": bs["batch"], "shape_samples_per_s": round(bs[key], 2),
            "dggn_batch": bd["batch"], "dggn_samples_per_s": round(bd[key], 2),
            "shape_s": round(SCHEDULE["shape_samples"] / bs[key], 1),
            "outcome_s": round(SCHEDULE["outcome_samples"] / bd[key], 1),
            "wall_s": round(wall, 1), "wall_plus_compile_s": round(wall + compile_s, 1),
            "meets_10_min": wall <= TARGET_S, "meets_10_min_with_compile": wall + compile_s <= TARGET_S}
    by_batch = []
    for b in sorted({r["batch"] for r in sh} & {r["batch"] for r in dg}):
      rs, rd = [r for r in sh if r["batch"] == b][0], [r for r in dg if r["batch"] == b][0]
      wall = SCHEDULE["shape_samples"] / rs["samples_per_s"] + SCHEDULE["outcome_samples"] / rd["samples_per_s"]
      by_batch.append({"batch": b, "wall_s": round(wall, 1), "meets_10_min": wall <= TARGET_S})
    if by_batch:
      g["projection_synced_by_batch"] = by_batch
    if bl:
      b = max(bl, key=lambda r: r["samples_per_s"])
      g["baseline_outcome_s"] = round(SCHEDULE["outcome_samples"] / b["samples_per_s"], 1)
    out["by_model_config"].append(g)
  proj = [g for g in out["by_model_config"] if "projection_synced" in g]
  if proj:
    best = min(proj, key=lambda g: g["projection_synced"]["wall_s"])
    out["best"] = {k: best[k] for k in ("image_size", "dtype", "projector_impl", "projection_synced",
                                        "projection_pipelined") if k in best}
  for pm in [r for r in _ok(results) if r["feed"] == "premade"]:
    s_ms, p_ms = pm["sampled_step_median_ms"], pm["step_median_ms"]
    out["pipeline"].append({
        "stage": pm["stage"], "image_size": pm["size"], "batch": pm["batch"], "dtype": pm["dtype"],
        "impl": pm["impl"], "pairs": pm["timed_steps"], "sampled_step_ms": round(s_ms, 3),
        "premade_step_ms": round(p_ms, 3), "sampling_cost_ms": round(pm["paired_diff_median_ms"], 3),
        "sampling_cost_frac": round(pm["paired_diff_median_ms"] / s_ms, 5),
        "sampler_alone_ms": round(pm["sampler_alone_median_ms"], 3),
        "sampler_alone_frac": round(pm["sampler_alone_median_ms"] / s_ms, 5),
        "batch_bytes": pm["batch_bytes"]})
  return out


# --------------------------------------------------------------------------------------------------
# Main
# --------------------------------------------------------------------------------------------------


def _write(result, path):
  from dggn_jax.io import atomic_write_json
  Path(path).parent.mkdir(parents=True, exist_ok=True)
  atomic_write_json(path, result)


def parse(argv=None):
  ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
  ap.add_argument("--mode", choices=("gpu", "cpu"), default=None,
                  help="defaults for sizes, batches, data and timing (default: gpu if JAX has a GPU)")
  ap.add_argument("--quick", action="store_true",
                  help="CPU smoke run: image 32, batch 4, float32, 2 timed steps; writes to the temp dir "
                       "unless --out")
  ap.add_argument("--out", default=None,
                  help="JSON path (default benchmarks/results/train_<mode>.json; rewritten after every "
                       "configuration)")
  ap.add_argument("--stages", type=_strs, default=list(STAGES),
                  help="comma list of shape,dggn,baseline (default all three)")
  ap.add_argument("--sizes", type=_ints, default=None,
                  help="comma list of image sizes, powers of two (gpu: 128, cpu: 32)")
  ap.add_argument("--batches", type=_ints, default=None,
                  help="comma list of batch sizes, in the order tried (gpu: 256,512,128,32; cpu: 4,16)")
  ap.add_argument("--anchor", type=int, default=None,
                  help="batch at which every dtype/impl combination runs first (gpu: 256, cpu: 4)")
  ap.add_argument("--dtypes", type=_strs, default=None,
                  help="comma list of float32,bfloat16 (default both; --quick: float32)")
  ap.add_argument("--impls", type=_strs, default=None,
                  help="comma list of xla,pallas (gpu default both, cpu xla only)")
  ap.add_argument("--pipeline-batches", type=_ints, default=None,
                  help="batches of the premade-batch comparison (default the anchor)")
  ap.add_argument("--no-pipeline", action="store_true", help="skip the premade-batch comparison")
  ap.add_argument("--pregrasp", choices=("scene", "gripper"), default="gripper",
                  help="the outcome stages' model.pregrasp: gripper (the default model) draws the "
                       "gripper into every image in the step, scene does not (what drawing costs)")
  ap.add_argument("--scenes", type=int, default=None, help="synthetic scenes on device (gpu 16, cpu 8)")
  ap.add_argument("--grasps-per-scene", type=int, default=None, help="synthetic grasps per scene")
  ap.add_argument("--warmup", type=int, default=None, help="untimed steps after the first")
  ap.add_argument("--steps", type=int, default=None, help="timed steps per configuration (gpu 10, cpu 5)")
  ap.add_argument("--pipelined-steps", type=int, default=None,
                  help="steps dispatched back to back with one sync after the timed ones (gpu 10, "
                       "cpu 0: on CPU a step is seconds and this adds nothing)")
  ap.add_argument("--max-timed-s", type=float, default=None,
                  help="stop timing a configuration after this many seconds (at least 3 steps)")
  ap.add_argument("--time-budget", type=float, default=None,
                  help="seconds from the start after which the remaining configurations are skipped "
                       "(gpu 200, cpu 1500); the next one is skipped too if it would likely end later")
  args = ap.parse_args(argv)
  import jax
  if args.mode is None:
    args.mode = "cpu" if args.quick or jax.default_backend() == "cpu" else "gpu"
  d = MODES["quick" if args.quick else args.mode]
  for k, v in (("sizes", d["sizes"]), ("batches", d["batches"]), ("anchor", d["anchor"]),
               ("scenes", d["scenes"]), ("grasps_per_scene", d["grasps"]), ("warmup", d["warmup"]),
               ("steps", d["steps"]), ("pipelined_steps", d["pipelined_steps"]), ("max_timed_s", d["max_timed_s"]),
               ("time_budget", d["time_budget"])):
    if getattr(args, k) is None:
      setattr(args, k, v)
  if args.dtypes is None:
    args.dtypes = ["float32"] if args.quick else ["float32", "bfloat16"]
  if args.impls is None:
    args.impls = ["xla", "pallas"] if args.mode == "gpu" else ["xla"]
  bad = [s for s in args.stages if s not in STAGES] + [x for x in args.dtypes if x not in (
      "float32", "bfloat16")] + [x for x in args.impls if x not in ("xla", "pallas")]
  if bad:
    ap.error(f"unknown stage/dtype/impl {bad}")
  if not {(dt, im) for dt, im in COMBOS if dt in args.dtypes and im in args.impls}:
    ap.error("no dtype/impl combination left")
  if args.mode == "cpu" and "pallas" in args.impls:
    ap.error("projector_impl pallas needs a GPU")
  if args.out is None:
    args.out = (os.path.join(tempfile.gettempdir(), "bench_train_quick.json") if args.quick else
                str(Path(__file__).parent / "results" / f"train_{args.mode}.json"))
  return args


def main(argv=None):
  t_start = time.perf_counter()
  args = parse(argv)
  import jax
  import jaxlib
  if args.mode == "gpu" and jax.default_backend() != "gpu":
    raise SystemExit(f"--mode gpu needs a GPU backend, JAX has {jax.default_backend()!r}")
  dev = jax.devices()[0]
  from dggn_jax.versions import host_line
  result = {
      "benchmark": "train", "mode": args.mode, "quick": args.quick,
      "label": "CPU" if dev.platform == "cpu" else dev.device_kind,
      "device": dev.device_kind, "platform": dev.platform, "num_devices": jax.device_count(),
      "jax_version": jax.__version__, "jaxlib_version": jaxlib.__version__,
      "python": platform.python_version(), "host_cpu_count": os.cpu_count(),
      "host_cpu": platform.processor() or platform.machine(), "cpu": host_line(), "argv": sys.argv[1:],
      "loadavg_at_start": [round(x, 2) for x in os.getloadavg()],
      "note": ("CPU figures: absolute times on this host only (other processes may share its cores; "
               "each config records the 1-min load average before and after)" if dev.platform == "cpu"
               else f"{dev.device_kind} figures"),
      "settings": {k: getattr(args, k) for k in (
          "stages", "sizes", "batches", "anchor", "dtypes", "impls", "pipeline_batches", "no_pipeline", "pregrasp",
          "scenes", "grasps_per_scene", "warmup", "steps", "pipelined_steps", "max_timed_s",
          "time_budget")},
      "model_configs": {}, "data": {}, "configs": {}, "skipped": [], "errors": []}
  _log(f"device {dev.device_kind} x{jax.device_count()}, jax {jax.__version__}, "
       f"{os.cpu_count()} host cpus, budget {args.time_budget:.0f} s -> {args.out}")
  for size in args.sizes:
    for st in STAGES:
      try:
        result["model_configs"][f"{st}/{size}"] = {
            k: v for k, v in dataclasses.asdict(model_config(st, size, "float32", "xla", args.pregrasp)).items()
            if k not in ("dtype", "projector_impl")}
      except ValueError as e:
        raise SystemExit(str(e))
  cache = DataCache(args.scenes, args.grasps_per_scene)
  first = [(d, i) for d, i in COMBOS if d in args.dtypes and i in args.impls][0]
  keep = {"_want": set() if args.no_pipeline else {
      _name(_cfg(st, z, b, *first, feed="premade")) for st in args.stages for z in args.sizes
      for b in (args.pipeline_batches or [args.anchor if args.anchor in args.batches else args.batches[0]])}}
  durations: dict = {}
  deadline = t_start + args.time_budget
  for c in plan(args, result["configs"]):
    name = _name(c)
    now = time.perf_counter()
    guess = _predict(durations, c)
    if now + guess > deadline:
      why = (f"time budget: {now - t_start:.0f} s of {args.time_budget:.0f} s used, this one would "
             f"take about {guess:.0f} s")
      result["skipped"].append({"config": name, "reason": why})
      _log(f"[skip] {name}: {why}")
      continue
    _log(f"[run ] {name} ...")
    try:
      r = run_config(c, cache, args, keep)
    except Exception as e:  # noqa: BLE001 - keep what was measured, say what broke
      traceback.print_exc()
      r = {"error": f"{type(e).__name__}: {e}"[:2000]}
      result["errors"].append(name)
    r.update(c, seconds=round(time.perf_counter() - now, 2))
    if "samples_per_s" in r:  # this stage's share of the paper's schedule at this rate
      n = SCHEDULE["shape_samples" if c["stage"] == "shape" else "outcome_samples"]
      r.update(stage_schedule_samples=n, stage_schedule_s=round(n / r["samples_per_s"], 1))
    result["configs"][name] = r
    durations.setdefault((c["stage"], c["size"]), []).append(r["seconds"])
    result["data"] = {str(k): v for k, v in cache.info.items()}
    if "samples_per_s" in r:
      extra = (f" (pipelined {r['pipelined_samples_per_s']:.1f})" if "pipelined_samples_per_s" in r else
               f" vs sampled {r['sampled_step_median_ms']:.1f} ms, paired diff "
               f"{r['paired_diff_median_ms']:.2f} ms" if "sampled_step_median_ms" in r else "")
      _log(f"[done] {name}: compile {r['compile_total_s']:.1f} s (lower {r['lower_s']:.1f}, compile "
           f"{r['compile_s']:.1f}, first step {r['first_step_s']:.2f}); step {r['step_median_ms']:.1f} ms "
           f"median = {r['samples_per_s']:.1f} samples/s{extra}; loss {r['loss_first']:.4g} -> "
           f"{r['loss_last']:.4g}; load {r['loadavg_1min']}; {r['seconds']:.0f} s")
    else:
      _log(f"[fail] {name}: {r.get('error', '?')[:300]}")
    try:
      result["summary"] = summarise(result["configs"])
    except Exception as e:  # noqa: BLE001
      result["summary"] = {"error": f"{type(e).__name__}: {e}"}
    result["elapsed_s"] = round(time.perf_counter() - t_start, 1)
    _write(result, args.out)
  result["summary"] = summarise(result["configs"])
  result["elapsed_s"] = round(time.perf_counter() - t_start, 1)
  _write(result, args.out)
  best = result["summary"].get("best")
  if best:
    p = best["projection_synced"]
    _log(f"best: {best['image_size']}px {best['dtype']} {best['projector_impl']}: shape b{p['shape_batch']} "
         f"{p['shape_samples_per_s']:.0f}/s + dggn b{p['dggn_batch']} {p['dggn_samples_per_s']:.0f}/s -> "
         f"2.4M samples in {p['wall_s']:.0f} s ({'meets' if p['meets_10_min'] else 'misses'} 10 min; "
         f"{p['wall_plus_compile_s']:.0f} s with compile)")
  for p in result["summary"]["pipeline"]:
    _log(f"pipeline {p['stage']} b{p['batch']}: sampled {p['sampled_step_ms']:.2f} ms vs premade "
         f"{p['premade_step_ms']:.2f} ms, paired diff {p['sampling_cost_ms']:.2f} ms (sampler alone "
         f"{p['sampler_alone_ms']:.2f} ms)")
  _log(f"{len(result['configs'])} run, {len(result['skipped'])} skipped, {len(result['errors'])} failed; "
       f"wrote {args.out} ({result['elapsed_s']:.0f} s)")
  return 0


if __name__ == "__main__":
  sys.exit(main())
