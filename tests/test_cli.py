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


EPYC_CPUINFO = """processor\t: 0
vendor_id\t: AuthenticAMD
cpu family\t: 25
model\t\t: 17
model name\t: AMD EPYC 9B14
stepping\t: 1
flags\t\t: fpu sse4_2 avx avx2 avx512f avx512bw

processor\t: 1
model name\t: Another CPU
"""


def test_the_host_is_named_by_its_first_processor():
  import os
  import platform

  from dggn_jax import versions
  assert versions.cpu_summary(EPYC_CPUINFO) == "AMD EPYC 9B14 (family 25, model 17, stepping 1, avx512f)"
  no_avx512 = EPYC_CPUINFO.replace(" avx512f avx512bw", "").replace("cpu family\t: 25\n", "")
  assert versions.cpu_summary(no_avx512) == "AMD EPYC 9B14 (model 17, stepping 1, avx2)"
  assert versions.cpu_summary("Processor\t: ARMv8 rev 1\n") == "ARMv8 rev 1"
  assert versions.cpu_summary("") == versions.cpu_summary("processor\t: 0\n") == ""
  line = versions.host_line()
  assert line.endswith(f", {len(os.sched_getaffinity(0))} CPUs, {platform.machine()}")
  if versions.CPUINFO.exists():
    assert line.startswith(versions.cpu_summary(versions.CPUINFO.read_text()))


def test_seeds_flag_becomes_the_recipes_seeds_and_refuses_nonsense(capsys):
  import pytest
  from dggn_jax import pipeline_cli
  from dggn_jax.recipe import load_recipe
  args = argparse.Namespace(set=["shape.steps=3"], seeds=4)
  assert pipeline_cli._overrides(args) == ["shape.steps=3", "seeds=4"]
  assert load_recipe("quickstart", pipeline_cli._overrides(args)).seeds == 4
  assert pipeline_cli._overrides(argparse.Namespace(set=None, seeds=None)) == []
  with pytest.raises(SystemExit):
    cli.main(["reproduce", "--recipe", "quickstart", "--workdir", "w", "--seeds", "0"])
  assert "--seeds: must be an integer >= 1, got '0'" in capsys.readouterr().err
