"""``dggn quickstart``, ``dggn reproduce`` and the late stages as commands of their own.

    dggn quickstart [--workdir runs/quickstart]            # the built-in small recipe, end to end
    dggn reproduce --recipe data_gen/vr_grasping_101.toml --workdir runs/vr101 [--stages ...]
    dggn evaluate|plan|report --recipe R --workdir W       # one stage on the same recipe and workdir

Every command resumes: run it again after an interruption and finished work is skipped.
"""

from __future__ import annotations

import argparse
import signal
import time
from pathlib import Path

from dggn_jax import layout

_STAGE_COMMANDS = {"evaluate": "outcome accuracy by category x elevation and shape IoU (Tables I-II)",
                   "plan": "planning success in simulation with both models and planners (Table III)",
                   "report": "the markdown report and its figures"}

# The --help text under each command's description: the module docstring without its RST title.
_USAGE = __doc__.split("\n", 2)[2]
_WORKDIR_HELP = ("the run's directory: every stage writes its outputs here and a re-run resumes from "
                 "them; its data sections ([objects], [render], [label], [eval_label], [gripper]) "
                 "are fixed by its first run, later sections may change; a new one must be empty "
                 "or hold only what dggn writes")


def enable_compile_cache(path: Path) -> None:
  """JAX's persistent compilation cache in ``path``: a resumed or repeated run loads the compiled
  MJX trials and training steps instead of compiling them again (tens of seconds each on a GPU)."""
  import jax
  path.mkdir(parents=True, exist_ok=True)
  jax.config.update("jax_compilation_cache_dir", str(path))
  jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)


def _terminated(signum, frame):
  raise KeyboardInterrupt(f"signal {signum}")


def _run(recipe_name, workdir, stages, progress=True, overrides=(), compile_cache=True,
         overlap: str = "auto") -> int:
  from dggn_jax.pipeline import STAGES, Pipeline, overlap_modes
  from dggn_jax.recipe import load_recipe
  recipe = load_recipe(recipe_name, overrides or ())
  stages = list(stages or STAGES)
  t0 = time.perf_counter()
  # Pipeline first: it checks the workdir, and a recipe that uses MuJoCo Warp has it turn JAX's GPU
  # preallocation off, which only works before overlap_modes (or anything) starts JAX's backends
  pipe = Pipeline(recipe, workdir, progress=progress)  # holds the workdir's lock until close()
  # `timeout` or a scheduler's SIGTERM: the stage in flight records its time before the exit
  previous = signal.signal(signal.SIGTERM, _terminated)
  try:
    pipe.overlap, pipe.ahead = overlap_modes(recipe, overlap)
    if compile_cache:
      enable_compile_cache(layout.cache_dir(workdir))
    times = pipe.run(stages)
  finally:
    signal.signal(signal.SIGTERM, previous)
    pipe.close()
  total = time.perf_counter() - t0
  print("\nstage times: " + ", ".join(f"{k} {v:.0f} s" for k, v in times.items()) + f"; total {total:.0f} s")
  report = layout.report_file(workdir)
  if report.exists():
    print(f"report: {report}")
  return 0


def _overrides(args) -> list[str]:
  """The recipe overrides of the command line: every --set, then --seeds."""
  return list(args.set or ()) + ([f"seeds={args.seeds}"] if args.seeds is not None else [])


def _quickstart(args) -> int:
  return _run("quickstart", args.workdir, args.stages, not args.no_progress, _overrides(args),
              not args.no_compile_cache, args.overlap)


def _reproduce(args) -> int:
  return _run(args.recipe, args.workdir, args.stages, not args.no_progress, _overrides(args),
              not args.no_compile_cache, args.overlap)


def _stage(name):
  return lambda args: _run(args.recipe, args.workdir, [name], not args.no_progress, _overrides(args),
                           not args.no_compile_cache)


def _positive(text: str) -> int:
  try:
    n = int(text)
  except ValueError:
    n = 0
  if n < 1:
    raise argparse.ArgumentTypeError(f"must be an integer >= 1, got {text!r}")
  return n


def register(subparsers, name: str) -> None:
  from dggn_jax.pipeline import STAGES
  from dggn_jax.recipe import builtin_recipes
  fmt = argparse.RawDescriptionHelpFormatter
  recipes = ", ".join(builtin_recipes())
  if name == "quickstart":
    p = subparsers.add_parser("quickstart", formatter_class=fmt, help="the whole pipeline on the small built-in recipe",
                              description="Runs every stage of the built-in `quickstart` recipe (21 objects, "
                              "small images, short training; about 14 minutes on a 2-core CPU) and writes "
                              "WORKDIR/report/report.md.\n\n" + _USAGE)
    p.add_argument("--workdir", type=Path, default=Path("runs/quickstart"), help=_WORKDIR_HELP + "; default: runs/quickstart")
    p.set_defaults(func=_quickstart)
  elif name == "reproduce":
    p = subparsers.add_parser("reproduce", formatter_class=fmt, help="the whole pipeline of a recipe (paper scale)",
                              description="Runs the stages of a recipe in a workdir, resumably.\n\n" + _USAGE)
    p.add_argument("--recipe", required=True, help=f"a recipe TOML path or a built-in name ({recipes})")
    p.add_argument("--workdir", type=Path, required=True, help=_WORKDIR_HELP)
    p.set_defaults(func=_reproduce)
  else:
    p = subparsers.add_parser(name, formatter_class=fmt, help=_STAGE_COMMANDS[name],
                              description=f"The {name} stage of a recipe: {_STAGE_COMMANDS[name]}.\n\n" + _USAGE)
    p.add_argument("--recipe", required=True, help=f"a recipe TOML path or a built-in name ({recipes})")
    p.add_argument("--workdir", type=Path, required=True, help=_WORKDIR_HELP)
    p.set_defaults(func=_stage(name))
  if name in ("quickstart", "reproduce"):
    p.add_argument("--stages", nargs="+", choices=STAGES, metavar="STAGE",
                   help="run only these stages (in pipeline order): " + ", ".join(STAGES))
    p.add_argument("--overlap", choices=("auto", "on", "off"), default="auto",
                   help="on: train the shape network while label and eval_label run (it does not need "
                   "their grasps), and do the ahead work: compile the outcome stages', evaluate's and "
                   "plan's programs in a thread from the shape network's first step on (beside its "
                   "training, into the persistent compile cache) and initialise the networks while C "
                   "MuJoCo labels; off: one thing at a time; auto: the ahead work wherever JAX has a "
                   "GPU, the shape network beside the labelling too when both label with C MuJoCo "
                   "(backend \"mujoco\": the CPU cores); all off on a CPU-only machine, where the "
                   "threads would share the training's cores. MuJoCo Warp labels on a GPU refuse "
                   "\"on\" (its CUDA-graph captures fail training launched beside them)")
  p.add_argument("--set", action="append", metavar="SECTION.KEY=VALUE",
                 help="override a recipe setting (TOML value), e.g. --set shape.steps=100 "
                 "--set 'model.projector_impl=\"pallas\"'; repeatable")
  p.add_argument("--seeds", type=_positive, metavar="N",
                 help="train every outcome network (DGGN, baseline, oracle) with N training seeds; each "
                 "table cell is then the mean over them with its standard deviation, and DGGN minus "
                 "baseline gets a 95 %% interval across seeds (default: the recipe's seeds)")
  p.add_argument("--no-progress", action="store_true", help="no progress bars")
  p.add_argument("--no-compile-cache", action="store_true",
                 help="do not keep compiled programs in WORKDIR/xla_cache (kept by default, so a "
                 "resumed or repeated run skips recompilation)")


def register_quickstart(subparsers):
  register(subparsers, "quickstart")


def register_reproduce(subparsers):
  register(subparsers, "reproduce")


def register_evaluate(subparsers):
  register(subparsers, "evaluate")


def register_plan(subparsers):
  register(subparsers, "plan")


def register_report(subparsers):
  register(subparsers, "report")
