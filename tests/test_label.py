"""The labelling job: shard schema, determinism, resume, atomic writes, and 1 vs 4 devices."""

import dataclasses
import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from dggn_jax.data import shards as shards_mod
from dggn_jax.data.schema import shard_name, validate
from dggn_jax.data.shards import load_grasps, read_shard
from dggn_jax.scene import ObjectPose
from dggn_jax.sim.gripper import GripperSpec
from dggn_jax.sim.label import LabelJob, label_scenes, shard_seed
from dggn_jax.sim.primitives import box_asset
from dggn_jax.sim.settings import TrialSettings

# Same settings and batch as tests/test_sim.py, so one compiled trial serves both files (when one
# process runs both: serially, or in the same xdist worker).
SETTINGS = TrialSettings(iterations=10, ls_iterations=10, close_time=0.15, lift_time=0.25,
                         hold_time=0.05)
JOB = LabelJob(num_seeds=2, per_seed=8, batch_size=32)
SCENES = [
    ("a", box_asset(size=(0.05, 0.08, 0.12)), ObjectPose((0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0))),
    ("b", box_asset(size=(0.04, 0.06, 0.10)), ObjectPose((0.05, -0.02, 0.0), (0.96, 0.0, 0.0, 0.28))),
]


@pytest.fixture(scope="module")
def labelled(tmp_path_factory):
  out = tmp_path_factory.mktemp("shards")
  paths = label_scenes(SCENES, out, SETTINGS, seed=7, job=JOB, progress=False)
  return out, paths


def test_shards_follow_the_schema(labelled):
  out, paths = labelled
  assert [p.name for p in paths] == ["shard_a.npz", "shard_b.npz"]
  for p, (sid, _, _) in zip(paths, SCENES):
    arrays, meta = read_shard(p)
    n = JOB.num_seeds * JOB.per_seed
    assert arrays["action"].shape == (n, 6) and arrays["action"].dtype == np.float32
    assert set(arrays["scene_id"]) == {sid}
    assert meta["settings"] == SETTINGS.to_dict() and meta["job"] == JOB.to_dict()
    assert meta["shard_seed"] == shard_seed(7, sid)
    assert meta["counts"]["grasps"] == n and meta["counts"]["seeds_found"] == JOB.num_seeds
    assert not np.any(arrays["label"].astype(bool) & arrays["in_collision"])
  grasps = load_grasps(out)
  assert len(grasps["label"]) == 2 * JOB.num_seeds * JOB.per_seed
  assert not list(out.glob(".*.tmp"))  # atomic writes leave no temporaries


def test_schema_rejects_bad_shards(labelled):
  arrays, meta = read_shard(labelled[1][0])
  bad = dict(arrays, label=arrays["label"].astype(np.int64))
  with pytest.raises(ValueError, match="label"):
    validate(bad, meta)
  lie = dict(arrays, label=np.ones_like(arrays["label"]), in_collision=np.ones_like(arrays["in_collision"]))
  with pytest.raises(ValueError, match="in_collision"):
    validate(lie, meta)
  with pytest.raises(ValueError, match="scene_id"):
    shard_name("../evil")


def test_same_seed_gives_identical_bytes_and_another_seed_differs(labelled, tmp_path):
  out, paths = labelled
  again = label_scenes(SCENES[:1], tmp_path / "again", SETTINGS, seed=7, job=JOB, progress=False)
  assert again[0].read_bytes() == paths[0].read_bytes()
  other = label_scenes(SCENES[:1], tmp_path / "other", SETTINGS, seed=8, job=JOB, progress=False)
  assert not np.array_equal(read_shard(other[0])[0]["action"], read_shard(paths[0])[0]["action"])


def test_resume_skips_finished_shards_and_redoes_missing_ones(labelled, tmp_path, monkeypatch):
  out = tmp_path / "resume"
  first = label_scenes(SCENES, out, SETTINGS, seed=7, job=JOB, progress=False)
  stamp = first[0].stat().st_mtime_ns
  first[1].unlink()
  written = []
  real = shards_mod.write_shard
  monkeypatch.setattr("dggn_jax.sim.label.write_shard", lambda p, a, m: written.append(p) or real(p, a, m))
  label_scenes(SCENES, out, SETTINGS, seed=7, job=JOB, progress=False)
  assert written == [first[1]]
  assert first[0].stat().st_mtime_ns == stamp
  assert first[1].read_bytes() == labelled[1][1].read_bytes()
  with pytest.raises(ValueError, match="other settings"):
    label_scenes(SCENES, out, SETTINGS, seed=8, job=JOB, progress=False)


def test_a_killed_write_leaves_no_shard(tmp_path, monkeypatch):
  def dying_savez(fh, **arrays):
    fh.write(b"half a shard")
    raise KeyboardInterrupt  # the job is killed mid-write

  monkeypatch.setattr(np, "savez", dying_savez)
  with pytest.raises(KeyboardInterrupt):
    label_scenes(SCENES[:1], tmp_path, SETTINGS, seed=7, job=JOB, progress=False)
  assert not list(tmp_path.iterdir())  # neither the shard nor a temporary survives


@pytest.mark.slow
def test_one_and_four_devices_give_the_same_labels(labelled, tmp_path):
  """Four forced host devices in a subprocess (XLA_FLAGS must be set before jax is imported)."""
  script = textwrap.dedent(f"""
      import json, sys
      import jax
      assert len(jax.devices()) == 4, jax.devices()
      sys.path.insert(0, {str(Path(__file__).parent)!r})
      from test_label import JOB, SCENES, SETTINGS
      from dggn_jax.sim.label import label_scenes
      paths = label_scenes(SCENES[:1], {str(tmp_path)!r}, SETTINGS, seed=7, job=JOB, progress=False)
      print(json.dumps([str(p) for p in paths]))
  """)
  env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=4", JAX_PLATFORMS="cpu")
  proc = subprocess.run([sys.executable, "-c", script], env=env, capture_output=True, text=True,
                        timeout=600)
  assert proc.returncode == 0, proc.stderr[-3000:]
  path = Path(json.loads(proc.stdout.strip().splitlines()[-1])[0])
  four, _ = read_shard(path)
  one, _ = read_shard(labelled[1][0])
  for key in ("action", "label", "valid", "in_collision", "seed_index"):
    np.testing.assert_array_equal(four[key], one[key])


def test_label_cli_reads_a_render_workdir(tmp_path):
  """`dggn label --workdir W --objects DIR` labels the scenes of W/scenes.json into W/labels."""
  from dggn_jax import scenes
  from dggn_jax.layout import labels_dir
  from dggn_jax.objects import generate_set
  from dggn_jax.sim.cli import _workdir_scenes
  objset = generate_set(tmp_path / "objs", per_category={"cup": 1}, seed=0, name="one")
  made = scenes.sample_scenes(objset, 2, seed=0)
  scenes.save_scenes(tmp_path / "w" / "scenes.json", made)
  with pytest.raises(ValueError, match="needs --objects"):
    _workdir_scenes(tmp_path / "w", None)
  got = _workdir_scenes(tmp_path / "w", tmp_path / "objs")
  assert [g[0] for g in got] == [s.scene_id for s in made]
  assert [g[2] for g in got] == [s.pose for s in made] and got[0][1].name == "cup_000"
  assert labels_dir(tmp_path / "w", False) == tmp_path / "w" / "labels"  # what training reads
  with pytest.raises(ValueError, match="no scenes of split"):
    _workdir_scenes(tmp_path / "w", tmp_path / "objs", ["test"])  # one cup: train split only


def test_c_mujoco_backend_writes_the_same_schema_and_agrees_with_mjx(labelled, tmp_path):
  """backend="mujoco" labels the same grasps (same shard seed) in C MuJoCo; labels agree with MJX."""
  import dataclasses
  job = dataclasses.replace(JOB, backend="mujoco", processes=2)
  paths = label_scenes(SCENES, tmp_path, SETTINGS, seed=7, job=job, progress=False)
  agree = total = 0
  for p_c, p_mjx in zip(paths, labelled[1]):
    a_c, meta = read_shard(p_c)
    a_m, _ = read_shard(p_mjx)
    validate(a_c, meta)
    assert meta["job"]["backend"] == "mujoco"
    np.testing.assert_array_equal(a_c["action"], a_m["action"])  # same grasps from the same seed
    agree += int(np.sum(a_c["label"] == a_m["label"]))
    total += len(a_c["label"])
  assert agree / total >= 0.95, (agree, total)
  # Two scenes on two worker processes at once (one pool for the job) = one process, scene by scene.
  serial = label_scenes(SCENES, tmp_path / "serial", SETTINGS, seed=7,
                        job=dataclasses.replace(job, processes=1), progress=False)
  for p_pool, p_one in zip(paths, serial):
    a_pool, a_one = read_shard(p_pool)[0], read_shard(p_one)[0]
    for k in a_one:
      np.testing.assert_array_equal(a_pool[k], a_one[k], err_msg=k)
  with pytest.raises(ValueError, match="backend"):
    LabelJob(backend="bullet")


def test_a_label_job_refuses_stds_that_are_not_finite_and_negative_processes():
  for bad, match in (({"pos_std": float("inf")}, r"pos_std \(the perturbation std, in metres\) must be finite"),
                     ({"rot_std": float("nan")}, r"rot_std \(the perturbation std, in radians\) must be finite"),
                     ({"pos_std": -0.01}, "pos_std"), ({"processes": -1}, r"processes must be >= 0 \(0 = all cores\)")):
    with pytest.raises(ValueError, match=match):
      LabelJob(**bad)
  assert LabelJob(pos_std=0.0, rot_std=0.0, processes=0).pos_std == 0.0  # no perturbation: the seeds themselves


def test_shard_option_splits_scenes_between_workers():
  from dggn_jax.sim.cli import parse_shard, select_shard
  assert parse_shard("1/4") == (1, 4) and parse_shard(None) is None
  for bad in ("4/4", "x/2", "1", "-1/3"):
    with pytest.raises(ValueError, match="--shard"):
      parse_shard(bad)
  ids = [f"s{k}" for k in range(10)]
  parts = [select_shard(ids, (i, 3)) for i in range(3)]
  assert sorted(sum(parts, [])) == sorted(ids)  # the N workers cover every scene exactly once
  assert all(len(p) in (3, 4) for p in parts) and select_shard(ids, None) == ids


def test_chunks_cut_a_group_into_runs_of_about_n_rows():
  from dggn_jax.sim.label import _chunks
  assert _chunks(list("abcdefg"), [1000, 1000, 1000, 1000, 500, 100, 0], 128, 16) == [
      ["a", "b"], ["c", "d"], ["e", "f", "g"]]
  assert _chunks(["a"], [5], 128, 4) == [["a"]] and _chunks([], [], 128, 4) == []


def test_balanced_rounds_draw_until_each_seed_is_filled_or_hopeless():
  """Three seeds whose perturbations succeed 50 %, ~12 % and ~0.5 % of the time (a fake trial:
  success iff the x noise is below a per-seed threshold). Round after round, the first is filled
  at once, the second after more rounds, the third is given up before the cap."""
  from scipy.stats import norm
  from dggn_jax.sim.gripper import GripperSpec
  from dggn_jax.sim.label import _Prepared, _finish, _simulate
  from dggn_jax.sim.seeds import perturb
  job = LabelJob(num_seeds=3, per_seed=20, balanced=True, oversample=10, oversample_round=2,
                 pos_std=0.01, rot_std=0.0)
  seeds = np.zeros((3, 6), np.float32)
  seeds[:, 0] = [0.0, 1.0, 2.0]  # seed s sits at x = s
  thresholds = np.array([0.0, norm.ppf(0.12), norm.ppf(0.005)]) * job.pos_std
  fake = lambda a: {"success": (a[:, 0] - np.round(a[:, 0])) < thresholds[np.round(a[:, 0]).astype(int)],
                    "valid": np.ones(len(a), bool), "in_collision": np.zeros(len(a), bool)}
  rng = np.random.default_rng(0)
  acts, idx = perturb(seeds, job.per_seed * job.oversample_round, rng, pos_std=job.pos_std, rot_std=0.0)
  p = _Prepared("s", {}, ObjectPose((0, 0, 0), (1, 0, 0, 0)), ObjectPose((0, 0, 0), (1, 0, 0, 0)), 0, rng,
                seeds, acts.astype(np.float32), idx.astype(np.int32))
  calls = []
  res = _simulate([p], job, lambda k, a: calls.append(len(a[0])) or [fake(x) for x in a])[0]
  np.testing.assert_array_equal(res["success"], fake(p.actions)["success"])  # rows stay aligned
  drawn = np.bincount(p.seed_index, minlength=3)
  cap = job.per_seed * job.oversample
  assert drawn[0] == job.per_seed * job.oversample_round  # filled by the first round
  assert job.per_seed * job.oversample_round < drawn[1] <= cap
  assert drawn[2] < cap  # hopeless: given up early
  assert len(calls) >= 2
  arrays, meta = _finish(p, res, SETTINGS, GripperSpec(), job, 0)
  assert meta["dropped_seeds"] == [2] and meta["counts"]["drawn"] == drawn.sum()
  for s in (0, 1):
    lab = arrays["label"][arrays["seed_index"] == s]
    assert len(lab) == job.per_seed and lab.sum() == job.per_seed // 2
  with pytest.raises(ValueError, match="oversample_round"):
    LabelJob(oversample=2, oversample_round=3)


def test_mjx_job_prepares_many_scenes_on_a_process_pool_with_the_same_labels(tmp_path):
  """>= POOL_MIN_SCENES scenes: seeds are sampled in spawned CPU workers and the prepared trials
  travel back pickled; the shards equal those of in-process preparation, byte for byte."""
  from dggn_jax.sim.label import POOL_MIN_SCENES
  scenes = [(f"s{i}", box_asset(size=(0.04 + 0.002 * i, 0.07, 0.10), name=f"b{i}"),
             ObjectPose((0.01 * i, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0))) for i in range(POOL_MIN_SCENES)]
  job = dataclasses.replace(JOB, num_seeds=1, processes=2)
  stats: dict = {}
  pooled = label_scenes(scenes, tmp_path / "pool", SETTINGS, seed=7, job=job, progress=False, stats=stats)
  # The one structure group is simulated (and written) in chunks of CHUNK_CALLS calls' rows, all
  # on one compiled program.
  from dggn_jax.sim.label import CHUNK_CALLS
  assert len(stats["groups"]) == -(-POOL_MIN_SCENES // CHUNK_CALLS) >= 2
  assert sum(g["new_program"] for g in stats["groups"][1:]) == 0
  serial = label_scenes(scenes, tmp_path / "one", SETTINGS, seed=7,
                        job=dataclasses.replace(job, processes=1), progress=False)
  for a, b in zip(pooled, serial):
    x, y = read_shard(a)[0], read_shard(b)[0]
    for k in ("action", "label", "valid", "in_collision", "seed_index", "seeds"):
      np.testing.assert_array_equal(x[k], y[k], err_msg=k)


def test_a_settings_field_added_later_does_not_relabel_finished_shards():
  from dggn_jax.sim.label import _same_settings
  from dggn_jax.sim.settings import LABEL_SETTINGS
  stored = LABEL_SETTINGS.to_dict()
  del stored["max_plane_pairs"]  # a shard written before the field existed
  assert _same_settings(stored, LABEL_SETTINGS)
  assert not _same_settings(stored, LABEL_SETTINGS.replace(max_plane_pairs=2))
  assert not _same_settings({**stored, "no_such_field": 1}, LABEL_SETTINGS)
  assert not _same_settings(None, LABEL_SETTINGS)


def test_the_hand_of_a_label_directory_is_read_back_and_mixed_hands_are_refused(labelled, tmp_path):
  """What `dggn train --stage outcome` draws: the hand recorded in the shards, one for all."""
  from dggn_jax.data.shards import labelled_gripper, write_shard
  from dggn_jax.sim.cli import parse_gripper
  from dggn_jax.sim.gripper import GripperSpec
  out, paths = labelled
  assert labelled_gripper(out) == GripperSpec().to_dict()
  arrays, meta = read_shard(paths[0])
  mixed = tmp_path / "mixed"
  write_shard(mixed / "shard_a.npz", arrays, meta)
  write_shard(mixed / "shard_b.npz", arrays, dict(meta, gripper=dict(meta["gripper"], finger_force=40)))
  assert labelled_gripper(mixed) == GripperSpec().to_dict()  # 40 and 40.0: one hand
  write_shard(mixed / "shard_z.npz", arrays, dict(meta, gripper=GripperSpec(max_opening=0.1).to_dict()))
  with pytest.raises(ValueError, match="different grippers.*shard_z"):
    labelled_gripper(mixed)
  with pytest.raises(FileNotFoundError, match="dggn label"):
    labelled_gripper(tmp_path / "empty")
  assert parse_gripper(["max_opening=0.1", "palm_size=[0.25, 0.06, 0.05]"]) == GripperSpec(
      max_opening=0.1, palm_size=(0.25, 0.06, 0.05))
  for bad, match in ((["max_opening"], "KEY=VALUE"), (["max_opening=0.1.2"], "max_opening: expected a number, got '0.1.2'"),
                     (["opening=0.1"], "unknown --gripper keys"), (["max_opening=-0.1"], "positive")):
    with pytest.raises(ValueError, match=match):
      parse_gripper(bad)
  # NumPy scalars are numbers (one hand with the Python floats); a bool is not a force.
  assert GripperSpec(max_opening=np.float32(0.1), palm_size=np.array([0.25, 0.06, 0.05], np.float32).tolist()) \
      == GripperSpec(max_opening=float(np.float32(0.1)), palm_size=tuple(float(np.float32(x)) for x in (0.25, 0.06, 0.05)))
  with pytest.raises(ValueError, match="finger_force must be a positive finite number, got True"):
    GripperSpec(finger_force=True)


def test_verified_seeds_are_recorded_and_succeed_unperturbed(labelled):
  from dggn_jax.sim.model import build_trial_model
  from dggn_jax.sim.reference import reference_trials
  out, paths = labelled
  assert JOB.verify_seeds  # the default
  for path, (_, asset, pose) in zip(paths, SCENES):
    arrays, meta = read_shard(path)
    c = meta["counts"]
    assert meta["job"]["verify_seeds"] is True
    assert c["seed_candidates"] >= c["seeds_found"] + c["seeds_unverified"] and c["seeds_found"] >= 1
    tm = build_trial_model(asset, pose, settings=SETTINGS)
    assert reference_trials(tm, arrays["seeds"])["success"].all()


def test_an_unverified_job_samples_as_before_and_old_shards_count_as_unverified(tmp_path):
  from dggn_jax.data.shards import write_shard
  from dggn_jax.sim.label import _same_config
  from dggn_jax.sim.model import build_trial_model
  from dggn_jax.sim.seeds import antipodal_seeds
  old = dataclasses.replace(JOB, verify_seeds=False, backend="mujoco", processes=1)
  path, = label_scenes(SCENES[:1], tmp_path, SETTINGS, seed=7, job=old, progress=False)
  arrays, meta = read_shard(path)
  assert "seed_candidates" not in meta["counts"] and "seeds_unverified" not in meta["counts"]
  tm = build_trial_model(SCENES[0][1], SCENES[0][2], settings=SETTINGS)
  # the antipodal sampler alone, on the shard's rng, as before the field existed
  before = antipodal_seeds(tm, SCENES[0][1], JOB.num_seeds, np.random.default_rng(shard_seed(7, "a")))
  np.testing.assert_array_equal(arrays["seeds"], before.astype(np.float32))
  job = dict(meta["job"])
  del job["verify_seeds"]  # a shard written before the field existed: its seeds were not verified
  write_shard(path, arrays, dict(meta, job=job))
  _, meta = read_shard(path)
  assert _same_config(meta, SETTINGS, GripperSpec(), old, 7)
  assert not _same_config(meta, SETTINGS, GripperSpec(), dataclasses.replace(old, verify_seeds=True), 7)
  assert label_scenes(SCENES[:1], tmp_path, SETTINGS, seed=7, job=old, progress=False) == [path]  # resumed
  with pytest.raises(ValueError, match="other settings"):
    label_scenes(SCENES[:1], tmp_path, SETTINGS, seed=7, job=dataclasses.replace(old, verify_seeds=True), progress=False)
  assert not _same_config(dict(meta, job={k: v for k, v in job.items() if k != "per_seed"}), SETTINGS,
                          GripperSpec(), old, 7)  # only verify_seeds has a stand-in
  with pytest.raises(ValueError, match="verify_seeds must be True or False"):
    LabelJob(verify_seeds=1)
