"""The ``dggn`` command. Each stage registers its subcommand here; the work lives in the library.

A subcommand module exposes ``register(subparsers)`` (or the function named after a colon,
``module:function``), which adds its parser and sets ``func=callable(args) -> int``. Modules are imported only when their subcommand runs (``--help``
stays fast and a broken optional stage cannot break the others).
"""

from __future__ import annotations

import argparse
import importlib
import importlib.util
import sys

# name -> (module with register(subparsers), one-line help shown by `dggn --help`)
SUBCOMMANDS: dict[str, tuple[str, str]] = {
    "demo-projector": ("dggn_jax.demo", "project a voxelised shape to depth + silhouette and save a PNG"),
    "objects": ("dggn_jax.objects.cli", "generate, import, list and draw object sets"),
    "render": ("dggn_jax.render_cli", "render RGBD + silhouette of a set's scenes from the 32-view rig"),
    "label": ("dggn_jax.sim.cli", "label perturbed grasps of a set's scenes in batched MJX"),
    "train": ("dggn_jax.train.cli", "train the shape network (stage 1), DGGN or the baseline (stage 2)"),
    "evaluate": ("dggn_jax.pipeline_cli:register_evaluate",
                 "outcome accuracy by category x elevation (Tables I-II) and shape IoU"),
    "plan": ("dggn_jax.pipeline_cli:register_plan", "planning success in simulation (Table III)"),
    "report": ("dggn_jax.pipeline_cli:register_report", "the markdown report and figures of a workdir"),
    "quickstart": ("dggn_jax.pipeline_cli:register_quickstart",
                   "the whole pipeline on the small built-in recipe (minutes on a laptop CPU)"),
    "reproduce": ("dggn_jax.pipeline_cli:register_reproduce",
                  "the whole pipeline of a recipe, e.g. data_gen/vr_grasping_101.toml, resumable"),
}


def _available(module: str) -> bool:
  try:
    return importlib.util.find_spec(module) is not None
  except ModuleNotFoundError:  # a parent package that does not exist yet
    return False


def _plain_literals(parser: argparse.ArgumentParser) -> None:
  """Descriptions are often module docstrings: show their RST literals (``x``) as `x` in --help."""
  for p in [parser, *(c for a in parser._actions if isinstance(a, argparse._SubParsersAction)
                      for c in a.choices.values())]:
    if p.description:
      p.description = p.description.replace("``", "`")


def build_parser(argv: list[str]) -> argparse.ArgumentParser:
  parser = argparse.ArgumentParser(
      prog="dggn",
      description="DGGN (deep geometry-aware grasping network, ICRA 2018) in JAX, with its own "
      "data factory: objects -> RGBD renders -> MJX-labelled grasps -> shape and outcome networks.",
      formatter_class=argparse.RawDescriptionHelpFormatter,
      epilog="Run `dggn COMMAND --help` for the options of a command.")
  sub = parser.add_subparsers(dest="command", metavar="COMMAND")
  wanted = next((a for a in argv if not a.startswith("-")), None)
  for name, (target, help_text) in SUBCOMMANDS.items():
    module, _, func = target.partition(":")
    if not _available(module):
      continue
    if name == wanted:
      getattr(importlib.import_module(module), func or "register")(sub)
      _plain_literals(sub.choices[name])
    else:
      sub.add_parser(name, help=help_text, add_help=False)
  return parser


def main(argv: list[str] | None = None) -> int:
  argv = sys.argv[1:] if argv is None else list(argv)
  parser = build_parser(argv)
  args = parser.parse_args(argv)
  if not getattr(args, "func", None):
    parser.print_help()
    return 0 if args.command is None else 2
  try:
    return int(args.func(args) or 0)
  except (ValueError, FileNotFoundError, FileExistsError) as e:
    print(f"dggn {args.command}: error: {e}", file=sys.stderr)
    return 2


if __name__ == "__main__":
  sys.exit(main())
