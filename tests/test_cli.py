"""The `dggn` command: help lists every stage; the projector demo writes its figures."""

import argparse
import subprocess
import sys

import numpy as np
from PIL import Image

from dggn_jax import cli


def test_help_lists_subcommands(capsys):
  assert cli.main([]) == 0
  out = capsys.readouterr().out
  assert "demo-projector" in out


def test_unknown_subcommand_fails():
  r = subprocess.run([sys.executable, "-m", "dggn_jax.cli", "no-such-stage"], capture_output=True,
                     text=True)
  assert r.returncode != 0 and "invalid choice" in r.stderr


def test_demo_projector_writes_pngs(tmp_path):
  assert cli.main(["demo-projector", "--shape", "sphere", "--out", str(tmp_path)]) == 0
  img = np.asarray(Image.open(tmp_path / "projector_sphere.png"))
  assert img.ndim == 3 and img.shape[0] > 100 and img.std() > 10  # a real picture, not blank
  assert (tmp_path / "projector_sphere_local.png").exists()


def _parsers(parser, name):
  """(name, parser) of ``parser`` and of every sub(sub)command below it."""
  yield name, parser
  for action in parser._actions:
    if isinstance(action, argparse._SubParsersAction):
      for sub_name, sub in action.choices.items():
        yield from _parsers(sub, f"{name} {sub_name}")


def test_every_option_of_every_command_is_explained():
  """`dggn X --help` builds for every X, explains each argument, shows no RST ``literals``."""
  missing, rst = [], []
  for name in cli.SUBCOMMANDS:
    top = cli.build_parser([name])
    (sub,) = [a for a in top._actions if isinstance(a, argparse._SubParsersAction)]
    for full, parser in _parsers(sub.choices[name], name):
      parser.format_help()  # raises on a malformed help string (e.g. a stray %)
      missing += [f"{full} {a.option_strings or a.dest}" for a in parser._actions
                  if a.help is None and not isinstance(a, argparse._SubParsersAction)]
      if "``" in (parser.description or ""):
        rst.append(full)
  assert not missing, f"arguments without help: {missing}"
  assert not rst, f"descriptions with RST literals: {rst}"


def test_versions_name_the_installed_packages():
  import importlib.metadata
  import platform

  from dggn_jax import versions
  got = versions.versions()
  assert list(got) == ["python", *versions.PACKAGES]
  assert got["python"] == platform.python_version()
  assert got["jax"] == importlib.metadata.version("jax") and got["mujoco"] == importlib.metadata.version("mujoco")
  assert versions.package_version("no-such-distribution-dggn") == versions.NOT_INSTALLED
  line = versions.versions_line()
  assert line.startswith(f"Python {platform.python_version()}, jax {got['jax']}, ") and line.endswith(
      f"trimesh {got['trimesh']}")
