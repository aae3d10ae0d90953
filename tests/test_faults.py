"""Faults in a workdir: a second run beside a first, corrupt or non-finite files, unusable paths.

Each is refused with the file (or the other process) named and what to do, before anything is
written, or redone where a stage can redo it (an unreadable shard is labelled again, a broken
render rendered again).
"""

from __future__ import annotations

import dataclasses
import fcntl
import json
import os
import shutil
import signal
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest

from dggn_jax import pipeline, render_cli, workdir_lock
from dggn_jax.cli import main as dggn
from dggn_jax.data.shards import read_shard, write_shard
from dggn_jax.io import atomic_write_npz
from dggn_jax.recipe import load_recipe, recipe_from_dict
from dggn_jax.rig import DEFAULT_RIG
from dggn_jax.sim.gripper import GripperSpec
from dggn_jax.sim.label import LabelJob, label_scenes
from dggn_jax.sim.primitives import box_asset
from dggn_jax.sim.settings import TrialSettings
from dggn_jax.train import datasets

_HOLD = """
import sys, time
from dggn_jax import workdir_lock
workdir_lock.hold(sys.argv[1])
print("held", flush=True)
time.sleep(120)
"""


def _holder(workdir: Path) -> subprocess.Popen:
  """A process that holds ``workdir``'s lock until killed."""
  proc = subprocess.Popen([sys.executable, "-c", _HOLD, str(workdir)], stdout=subprocess.PIPE, text=True)
  assert proc.stdout.readline().strip() == "held"
  return proc


def _locked_elsewhere(workdir: Path) -> bool:
  """Whether another open file of the lock (as a second process would open it) is refused."""
  fd = os.open(workdir / ".dggn.lock", os.O_RDWR)
  try:
    fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
  except BlockingIOError:
    return True
  finally:
    os.close(fd)
  return False


def test_a_second_run_is_refused_naming_the_holder_and_a_killed_holders_lock_is_taken_over(tmp_path, capsys):
  work = tmp_path / "w"
  work.mkdir()
  proc = _holder(work)
  try:
    with pytest.raises(workdir_lock.WorkdirBusy, match=rf"in use by PID {proc.pid} on .*use another workdir"):
      pipeline.Pipeline(load_recipe("quickstart"), work, progress=False)
    assert dggn(["reproduce", "--recipe", "quickstart", "--workdir", str(work), "--no-progress"]) == 2
    assert f"in use by PID {proc.pid}" in capsys.readouterr().err
    assert dggn(["render", "--objects", str(tmp_path / "o"), "--out", str(work), "--no-progress"]) == 2
    assert f"in use by PID {proc.pid}" in capsys.readouterr().err
    assert sorted(p.name for p in work.iterdir()) == [".dggn.lock"]  # refused before any write
  finally:
    proc.send_signal(signal.SIGKILL)
    proc.wait()
  assert json.loads((work / ".dggn.lock").read_text())["pid"] == proc.pid  # left by the killed one
  pipe = pipeline.Pipeline(load_recipe("quickstart"), work, progress=False)
  assert json.loads((work / ".dggn.lock").read_text())["pid"] == os.getpid()
  assert (work / "recipe.json").exists() and _locked_elsewhere(work)
  pipe.close()
  assert not _locked_elsewhere(work)


def test_the_pipelines_of_one_process_share_the_lock_and_the_last_one_releases_it(tmp_path):
  import gc
  recipe = load_recipe("quickstart")
  first = pipeline.Pipeline(recipe, tmp_path, progress=False)
  second = pipeline.Pipeline(recipe, tmp_path, progress=False)  # the same process: not refused
  first.close()
  first.close()  # (idempotent: the second's hold stays)
  assert _locked_elsewhere(tmp_path)
  del second  # collected: released with it
  gc.collect()
  assert not _locked_elsewhere(tmp_path)
  with pytest.raises(ValueError, match=r"another \[render\] section"):  # a refused one holds nothing
    pipeline.Pipeline(load_recipe("quickstart", ["render.scenes_per_object=1"]), tmp_path, progress=False)
  assert not _locked_elsewhere(tmp_path)


# --------------------------------------------------------------------------------------------------
SETTINGS, JOB = TrialSettings(), LabelJob(num_seeds=1, per_seed=4)


def _shard(scene_id: str) -> tuple[dict, dict]:
  """A valid shard of four grasps, labelled (for label_scenes) with SETTINGS, JOB and seed 0."""
  n = 4
  arrays = {"scene_id": np.full(n, scene_id), "seed_index": np.zeros(n, np.int32),
            "action": np.zeros((n, 6), np.float32), "label": np.array([1, 0, 1, 0], np.uint8),
            "valid": np.ones(n, bool), "in_collision": np.zeros(n, bool), "seeds": np.zeros((1, 6), np.float32)}
  meta = {"schema_version": 1, "scene_id": scene_id, "object": {"name": "box", "category": "box"},
          "scene_pose": {}, "settled_pose": {}, "settings": SETTINGS.to_dict(), "gripper": GripperSpec().to_dict(),
          "job": JOB.to_dict(), "seed": 0, "shard_seed": 0, "dropped_seeds": [],
          "counts": {"grasps": n, "successes": 2, "drawn": n, "in_collision": 0, "seeds_found": 1}}
  return arrays, meta


def _flip(path: Path, member: str | None = None) -> None:
  """Flips 8 bytes of ``path``: in the middle of the zip member ``member``'s data, else of the file."""
  data = bytearray(path.read_bytes())
  at = len(data) // 2
  if member is not None:
    with zipfile.ZipFile(path) as z:
      info = z.getinfo(member)
    name_len, extra_len = np.frombuffer(data[info.header_offset + 26:info.header_offset + 30], "<u2")
    at = info.header_offset + 30 + int(name_len) + int(extra_len) + info.compress_size // 2
  data[at:at + 8] = bytes(b ^ 0xFF for b in data[at:at + 8])
  path.write_bytes(bytes(data))


def test_a_truncated_or_bit_flipped_shard_names_itself_and_is_labelled_again(tmp_path, monkeypatch):
  out = tmp_path / "labels"
  for sid in ("a", "b", "c"):
    write_shard(out / f"shard_{sid}.npz", *_shard(sid))
  truncated, flipped = out / "shard_a.npz", out / "shard_b.npz"
  truncated.write_bytes(truncated.read_bytes()[:300])
  _flip(flipped, "action.npy")
  for path in (truncated, flipped):
    with pytest.raises(ValueError, match=rf"{path} is not a readable grasp shard .*--stages label"):
      read_shard(path)
  relabelled = []

  def labelled(todo, *args):  # the simulation, stubbed: which scenes label_scenes labels again
    for scene, path in todo:
      relabelled.append(path.name)
      yield path, _shard(scene[0])

  monkeypatch.setattr("dggn_jax.sim.label._labelled", labelled)
  scenes = [(sid, None, None) for sid in ("a", "b", "c")]
  label_scenes(scenes, out, SETTINGS, 0, job=JOB, progress=False)
  assert relabelled == ["shard_a.npz", "shard_b.npz"]  # shard_c was fine: kept
  for sid in ("a", "b", "c"):
    read_shard(out / f"shard_{sid}.npz")


def test_the_grasp_loader_names_an_unreadable_shard_and_the_stage_that_redoes_it(tmp_path):
  for balanced, stage in ((False, "label"), (True, "eval_label")):
    d = tmp_path / ("labels_eval" if balanced else "labels")
    write_shard(d / "shard_a.npz", *_shard("a"))
    _flip(d / "shard_a.npz", "label.npy")
    with pytest.raises(ValueError, match=rf"shard_a.npz is unreadable \(BadZipFile: Bad CRC-32.*--stages {stage}`"):
      datasets.load_grasps(tmp_path, ["a"], balanced=balanced)


# --------------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def rendered(tmp_path_factory):
  """A render workdir of two scenes of a box (16 views of 16 px), and its arrays."""
  work = tmp_path_factory.mktemp("rendered")
  _render(work)
  arrays = {p.stem: render_cli.read_render(p) for p in sorted((work / "renders").glob("*.npz"))}
  assert len(arrays) == 2
  return work, arrays


def _render(work: Path) -> dict:
  """``render_workdir``'s summary: renders what is missing or broken."""
  rig = dataclasses.replace(DEFAULT_RIG, height=16, width=16)
  return render_cli.render_workdir("mem", work, scenes_per_object=2, seed=0, views="train",
                                   object_set=render_cli.InMemorySet([box_asset()]), progress=False, rig=rig)


def _copy(rendered, tmp_path) -> tuple[Path, list[str]]:
  work = tmp_path / "w"
  shutil.copytree(rendered[0], work)
  return work, sorted(rendered[1])


def test_a_truncated_or_bit_flipped_render_names_itself_and_the_render_stage_renders_it_again(rendered, tmp_path):
  work, (flipped, truncated) = _copy(rendered, tmp_path)
  _flip(work / "renders" / f"{flipped}.npz", "depth.npy")
  path = work / "renders" / f"{truncated}.npz"
  path.write_bytes(path.read_bytes()[:1000])
  for sid, error in ((flipped, r"BadZipFile: Bad CRC-32 for file 'depth.npy'"), (truncated, "BadZipFile")):
    with pytest.raises(ValueError, match=rf"{sid}.npz is unreadable \({error}.*--stages render"):
      datasets.load_renders(work, [sid])
  with pytest.raises(ValueError, match=rf"{truncated}.npz is unreadable"):
    datasets.load_voxels(work, [truncated])
  summary = _render(work)
  assert summary["rendered"] == 2 and summary["rendered_again"] == [flipped, truncated]
  for sid, want in rendered[1].items():  # as first rendered
    got = render_cli.read_render(work / "renders" / f"{sid}.npz")
    assert all(np.array_equal(got[k], want[k]) for k in want), sid
  assert _render(work)["rendered"] == 0


@pytest.mark.parametrize("key", ["depth", "view", "projection"])
def test_non_finite_depth_or_cameras_are_refused_by_the_loaders_and_rendered_again(rendered, tmp_path, key):
  work, (sid, other) = _copy(rendered, tmp_path)
  bad = dict(rendered[1][sid])
  bad[key] = bad[key].copy()
  bad[key].flat[5] = np.nan if key == "depth" else np.inf
  atomic_write_npz(work / "renders" / f"{sid}.npz", compress=True, **bad)
  with pytest.raises(ValueError, match=rf"{sid}.npz has non-finite values in {key}; .*--stages render"):
    datasets.load_renders(work, [other, sid])
  summary = _render(work)
  assert summary["rendered_again"] == [sid] and summary["skipped"] == 1
  views, _ = datasets.load_renders(work, [other, sid])
  assert np.isfinite(np.asarray(views.depth)).all()


# --------------------------------------------------------------------------------------------------
def test_a_workdir_that_is_a_file_or_cannot_be_made_is_refused(tmp_path):
  afile = tmp_path / "notes.txt"
  afile.write_text("mine")
  with pytest.raises(ValueError, match=r"the workdir .*notes.txt is a file, not a directory"):
    pipeline.Pipeline(load_recipe("quickstart"), afile, progress=False)
  with pytest.raises(ValueError, match=r"cannot make the workdir .*notes.txt/w \(Not a directory\)"):
    pipeline.Pipeline(load_recipe("quickstart"), afile / "w", progress=False)
  assert afile.read_text() == "mine"


def test_a_read_only_workdir_is_refused_before_anything_is_written(tmp_path, monkeypatch):
  work = tmp_path / "w"
  work.mkdir()
  if os.geteuid() == 0:  # root writes through a mode of 0o555: ask as a user would be answered
    real = os.access
    monkeypatch.setattr(os, "access", lambda p, mode, **kw: False if Path(p) == work else real(p, mode, **kw))
  else:
    work.chmod(0o555)
  try:
    with pytest.raises(ValueError, match=r"the workdir .*w is read-only for this user"):
      pipeline.Pipeline(load_recipe("quickstart"), work, progress=False)
  finally:
    work.chmod(0o755)
  assert list(work.iterdir()) == []


def test_a_missing_objects_path_is_refused_before_the_workdir_is_made(tmp_path, capsys):
  work, missing = tmp_path / "w", tmp_path / "my_objects"
  recipe = recipe_from_dict({"name": "own", "objects": {"path": str(missing)}}, "own")
  with pytest.raises(FileNotFoundError, match=r"\[objects\] path .*my_objects does not exist"):
    pipeline.Pipeline(recipe, work, progress=False)
  missing.mkdir()
  toml = tmp_path / "own.toml"
  toml.write_text(f'name = "own"\n[objects]\npath = "{missing}"\n')
  assert dggn(["reproduce", "--recipe", str(toml), "--workdir", str(work), "--no-progress"]) == 2
  assert "my_objects is not an object set (no manifest.json)" in capsys.readouterr().err
  assert not work.exists()  # no recipe.json, stages.json or xla_cache
