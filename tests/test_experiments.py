"""The experiment scripts under experiments/ still import and parse their arguments.

They run for minutes to hours on finished workdirs, so the tests only check what breaks first when the
package they drive is refactored: each script imports (with its sibling helpers, as `python
experiments/x.py` finds them) and its `--help` prints a usage line and exits 0.
"""

from __future__ import annotations

import importlib.util
import pathlib
import sys

import pytest

EXPERIMENTS = pathlib.Path(__file__).resolve().parent.parent / "experiments"
SCRIPTS = sorted(EXPERIMENTS.glob("*.py"))


def test_experiment_scripts_found():
  assert len(SCRIPTS) >= 10, f"expected the experiment scripts under {EXPERIMENTS}, found {SCRIPTS}"


@pytest.mark.parametrize("script", SCRIPTS, ids=lambda p: p.stem)
def test_experiment_help(script, monkeypatch, capsys):
  monkeypatch.syspath_prepend(str(EXPERIMENTS))
  monkeypatch.setattr(sys, "argv", [script.name, "--help"])
  spec = importlib.util.spec_from_file_location(f"experiment_{script.stem}", script)
  module = importlib.util.module_from_spec(spec)
  spec.loader.exec_module(module)  # the __main__ guard keeps main() from running on import
  with pytest.raises(SystemExit) as stop:
    module.main()
  assert stop.value.code == 0
  out = capsys.readouterr().out
  assert out.startswith("usage:") and script.name in out, out[:300]
