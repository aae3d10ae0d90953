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


def _load(script: pathlib.Path, monkeypatch):
  """The script as a module, its sibling helpers importable as `python experiments/x.py` finds them."""
  monkeypatch.syspath_prepend(str(EXPERIMENTS))
  spec = importlib.util.spec_from_file_location(f"experiment_{script.stem}", script)
  module = importlib.util.module_from_spec(spec)
  spec.loader.exec_module(module)  # the __main__ guard keeps main() from running on import
  return module


@pytest.mark.parametrize("script", SCRIPTS, ids=lambda p: p.stem)
def test_experiment_help(script, monkeypatch, capsys):
  monkeypatch.setattr(sys, "argv", [script.name, "--help"])
  module = _load(script, monkeypatch)
  with pytest.raises(SystemExit) as stop:
    module.main()
  assert stop.value.code == 0
  out = capsys.readouterr().out
  assert out.startswith("usage:") and script.name in out, out[:300]


def test_more_data_counts_every_call_of_every_stage(tmp_path, monkeypatch):
  """more_data's per-workdir time: a resumed stage's calls all count; an old record has only seconds."""
  import json
  from dggn_jax import layout
  more_data = _load(EXPERIMENTS / "more_data.py", monkeypatch)
  stages = {"label": {"seconds": 3.0, "calls": [{"seconds": 40.0}, {"seconds": 3.0}],
                      "seconds_all_calls": 43.0},
            "train_dggn": {"seconds": 12.25}}
  layout.stages_file(tmp_path).write_text(json.dumps(stages))
  assert more_data.stage_seconds(tmp_path) == 55.2  # 43 + 12.25, to a tenth


def test_compare_runs_puts_runs_side_by_side(tmp_path, monkeypatch, capsys):
  import json
  compare = _load(EXPERIMENTS / "compare_runs.py", monkeypatch)
  for name, acc in (("a", 61.0), ("b", 64.5)):
    (tmp_path / name / "results").mkdir(parents=True)
    ev = {"eval_grasps": {"cup": 1000, "mug": 200},
          "outcome": {m: {"30.0": {"all": acc + 1}, "15.0": {"all": acc}} for m in ("baseline", "dggn")},
          "shape": {"test": {"voxel_iou": 0.25}}}
    plan = {"tables": {"cem": {m: {"all": acc - 10} for m in ("baseline", "dggn")}}}
    if name == "a":
      plan["backend"] = "mujoco"
    (tmp_path / name / "results" / "evaluation.json").write_text(json.dumps(ev))
    (tmp_path / name / "planning.json").write_text(json.dumps(plan))  # a results folder's layout
  out = tmp_path / "runs.md"
  assert compare.main([str(tmp_path / "a"), str(tmp_path / "b"), "--out", str(out)]) == 0
  lines = capsys.readouterr().out.splitlines()
  assert lines[2] == "| evaluation grasps | 1,200 | 1,200 |"
  assert lines[3] == "| planning simulator | mujoco | eval_label's |"  # b's planning.json predates the field
  assert lines[4] == "| baseline CNN accuracy at 15 deg (%) | 61.00 | 64.50 |"  # elevations in order
  assert lines[5] == "| baseline CNN accuracy at 30 deg (%) | 62.00 | 65.50 |"
  assert "| DGGN + cem success (%) | 51.00 | 54.50 |" in lines
  assert out.read_text().startswith("Made by `python experiments/compare_runs.py ")
  assert compare.main([str(tmp_path / "a"), str(tmp_path / "missing")]) == 2
  assert "missing: no evaluation.json" in capsys.readouterr().err
  (tmp_path / "a" / "planning.json").write_text("{}")  # a run cut before planning finished
  assert compare.main([str(tmp_path / "a")]) == 2
  assert f"{tmp_path / 'a'}: its results lack 'tables'" in capsys.readouterr().err
