"""A training stage's programs compiled ahead (``train.loop.precompile_stage``), and what compiling
them beside another stage's training costs that training. What ``dggn reproduce`` does with
``--overlap`` auto on a GPU (``Pipeline._start_precompile``), measured apart, on synthetic data of the
real schema (``train.synthetic.make_synthetic``) with the paper-scale recipe's model:

1. cold: DGGN's outcome stage (``--steps`` steps, a fresh persistent compilation cache) compiles its
   own programs: its JAX compile seconds (``compile_clock``: tracing, lowering, XLA) and wall time.
2. ahead: ``precompile_stage`` of the same stage into another fresh cache, then the stage in the
   same process, as the pipeline runs it: the precompile's seconds, the stage's compile seconds
   (tracing and lowering again, the programs loaded, not compiled) and wall time.
3. beside: the shape stage trains for ``--budget`` seconds alone, then again (fresh cache) with
   the outcome stages' precompile started in a thread at its first step, as the pipeline does: the
   steps each reached and their logged samples/s after the first log.

    PYTHONPATH=src python benchmarks/bench_precompile.py --out benchmarks/results/precompile_h100.json
    PYTHONPATH=src python benchmarks/bench_precompile.py --quick     # CPU smoke test: small model

The JSON is rewritten after each part, so a killed run keeps what it measured.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import platform
import sys
import tempfile
import threading
import time
from pathlib import Path

import jax


def _timed_stage(model_cfg, cfg, data, workdir, **kw) -> dict:
  from dggn_jax import compile_clock
  from dggn_jax.train import train_stage
  t0, c0 = time.perf_counter(), compile_clock.seconds()
  out = train_stage(model_cfg, cfg, data, workdir, progress=False, **kw)
  rows = [json.loads(line) for line in open(Path(workdir) / "metrics.jsonl")]
  rates = [r["samples_per_s"] for r in rows if r.get("split") == "train"][1:]  # the first has the compile
  return {"seconds": round(time.perf_counter() - t0, 2), "compile_s": round(compile_clock.seconds() - c0, 2),
          "steps": int(out["step"]),
          "samples_per_s_mean": round(sum(rates) / len(rates), 1) if rates else None}


PARTS = ("cold", "ahead", "shape_alone", "shape_beside_precompile")


def _setup(quick: bool):
  from dggn_jax.recipe import load_recipe
  from dggn_jax.train.synthetic import make_synthetic
  recipe = load_recipe("quickstart" if quick else "data_gen/vr_grasping_101.toml")
  model = recipe.model
  if jax.default_backend() == "gpu":
    model = dataclasses.replace(model, projector_impl="pallas")  # as benchmarks/gpu_vr101.sh runs it
  scenes, grasps = (6, 16) if quick else (32, 256)
  data = make_synthetic(num_scenes=scenes, grasps_per_scene=grasps, size=model.image_size, seed=0,
                        grid=model.voxel_grid)
  return recipe, model, data


def run_part(part: str, args, tmp: Path) -> dict:
  """One part in this (fresh) process, with its own empty persistent cache. Each first builds the
  DGGN once, as train_shape has in a pipeline before the outcome stages: the initialisers' small
  programs are then in memory, not part of what is measured."""
  from dggn_jax import compile_clock
  from dggn_jax.models import build
  from dggn_jax.pipeline_cli import enable_compile_cache
  from dggn_jax.train.loop import precompile_stage
  compile_clock.install()
  recipe, model, data = _setup(args.quick)
  dggn = dataclasses.replace(model, use_geometry=True)
  outcome = dataclasses.replace(recipe.training("dggn", "outcome"), steps=args.steps, log_every=25,
                                eval_every=args.steps, checkpoint_every=args.steps, val_batches=2,
                                time_budget_s=None, keep_best=None)
  shape = dataclasses.replace(recipe.training("dggn", "shape"), steps=10 ** 6, log_every=25,
                              eval_every=10 ** 6, checkpoint_every=10 ** 6, val_batches=2,
                              time_budget_s=args.budget)
  enable_compile_cache(tmp / f"cache_{part}")  # as dggn reproduce has it, empty
  jax.block_until_ready(build(dggn, outcome.seed)[1])
  if part == "cold":
    return _timed_stage(dggn, outcome, data, tmp / part)
  if part == "ahead":
    t0, c0 = time.perf_counter(), compile_clock.seconds()
    programs = precompile_stage(dggn, outcome, data)
    ahead = {"programs": programs, "seconds": round(time.perf_counter() - t0, 2),
             "compile_s": round(compile_clock.seconds() - c0, 2)}
    return dict(_timed_stage(dggn, outcome, data, tmp / part), precompile=ahead)
  if part == "shape_alone":
    return _timed_stage(dggn, shape, data, tmp / part)
  baseline = dataclasses.replace(model, use_geometry=False)
  beside: dict = {}

  def precompile():
    t1 = time.perf_counter()
    beside["programs"] = precompile_stage(dggn, outcome, data) + precompile_stage(baseline, outcome, data)
    beside["seconds"] = round(time.perf_counter() - t1, 2)

  thread = threading.Thread(target=precompile, name="precompile", daemon=True)
  out = _timed_stage(dggn, shape, data, tmp / part, on_compiled=thread.start)
  thread.join()
  return dict(out, precompile=beside)


def main(argv=None) -> int:
  p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
  p.add_argument("--quick", action="store_true", help="the quickstart recipe's small model (CPU smoke test)")
  p.add_argument("--steps", type=int, default=200, help="steps of the outcome stage in parts 1 and 2")
  p.add_argument("--budget", type=float, default=60.0, help="seconds of shape training in part 3")
  p.add_argument("--out", type=Path, default=None, help="JSON to write (default: print only)")
  p.add_argument("--part", choices=PARTS, help=argparse.SUPPRESS)  # one part, in a process of its own
  p.add_argument("--tmp", type=Path, help=argparse.SUPPRESS)
  args = p.parse_args(argv)
  if args.part:
    print("PART " + json.dumps(run_part(args.part, args, args.tmp)), flush=True)
    return 0
  import subprocess
  result = {"host": f"{platform.node()} {jax.devices()[0].device_kind}", "jax": jax.__version__,
            "outcome_steps": args.steps, "shape_budget_s": args.budget}
  with tempfile.TemporaryDirectory() as tmp:
    for part in PARTS:
      cmd = [sys.executable, __file__, "--part", part, "--tmp", tmp, "--steps", str(args.steps),
             "--budget", str(args.budget)] + (["--quick"] if args.quick else [])
      done = subprocess.run(cmd, capture_output=True, text=True)
      lines = [line for line in done.stdout.splitlines() if line.startswith("PART ")]
      result[part] = json.loads(lines[-1][5:]) if lines else {"error": done.stderr[-1500:]}
      print(json.dumps({part: result[part]}), flush=True)
      if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(result, indent=1) + "\n")
  return 0


if __name__ == "__main__":
  sys.exit(main())
