"""Procedural object factory: geometry, collision pieces, physics, sets, determinism, sheet, CLI."""

import hashlib
import json

import mujoco
import numpy as np
import pytest
import trimesh
from scipy.spatial import ConvexHull

from dggn_jax.cli import main as cli_main
from dggn_jax.objects import CATEGORIES, ObjectAsset, ObjectSet, generate_object, generate_set
from dggn_jax.objects.generators import CATEGORY_PHYSICS, MAX_RADIUS
from dggn_jax.objects.sets import VR101_COUNTS, generate_standard_set, split_counts
from dggn_jax.objects.sheet import draw_contact_sheet, render_asset
from dggn_jax.rig import DEFAULT_GRID
from dggn_jax.scene import ObjectPose, piece_volumes, scene_spec

SEEDS = range(12)


@pytest.fixture(scope="module")
def objects():
  return {c: [generate_object(c, s, f"{c}_{s}") for s in SEEDS] for c in CATEGORIES}


def _max_r(v):
  return float(np.linalg.norm(v[:, :2], axis=1).max())


def _outside_distance(points, asset):
  """(n,) signed distance-like value of points to the union of piece hulls (<= 0 inside some piece)."""
  eqs = [ConvexHull(np.asarray(p)).equations for p in asset.pieces]
  return np.min(np.stack([np.max(points @ e[:, :3].T + e[:, 3], axis=1) for e in eqs]), axis=0)


@pytest.mark.parametrize("category", CATEGORIES)
def test_visual_mesh_is_watertight_consistent_positive(objects, category):
  for a in objects[category]:
    m = trimesh.Trimesh(a.visual_vertices, a.visual_faces, process=False)
    assert m.is_watertight, a.name
    assert m.is_winding_consistent, a.name
    assert m.volume > 0, a.name


@pytest.mark.parametrize("category", CATEGORIES)
def test_frame_and_grid_fit(objects, category):
  lo, hi = np.asarray(DEFAULT_GRID.lower), np.asarray(DEFAULT_GRID.upper)
  for a in objects[category]:
    v = a.visual_vertices
    assert abs(v[:, 2].min()) < 1e-9, "base must be at z = 0"
    assert _max_r(v) <= MAX_RADIUS + 1e-9
    assert np.all(v[:, 2] <= hi[2]) and MAX_RADIUS + 0.03 <= hi[0] and -(MAX_RADIUS + 0.03) >= lo[0]
    for p in a.pieces:
      assert p[:, 2].min() >= -1e-9 and _max_r(p) <= MAX_RADIUS + 0.003


def test_sizes_in_issue_ranges(objects):
  for a in objects["bottle"]:
    v, p = a.visual_vertices, a.params
    assert 0.15 <= v[:, 2].max() <= 0.30
    assert 0.025 - 1e-9 <= _max_r(v) <= 0.045 + 1e-9
    assert 0.010 <= p["neck_radius"] <= 0.016
    top = v[v[:, 2] > v[:, 2].max() - 0.5 * p["cap_height"]]  # the cap sits on the neck
    assert _max_r(top) <= p["neck_radius"] + 0.003
  for cat in ("cup", "mug"):
    for a in objects[cat]:
      v, p = a.visual_vertices, a.params
      body = v[np.abs(v[:, 1]) > 0.01] if cat == "mug" else v  # away from the handle's plane
      assert 0.07 <= v[:, 2].max() <= 0.12
      rim = body[body[:, 2] > v[:, 2].max() - 0.002]
      assert 0.030 - 1e-9 <= _max_r(rim) <= 0.045 + 1e-6
      assert 0.003 <= p["wall"] <= 0.006
  for a in objects["mug"]:
    p = a.params
    assert 0.004 <= p["handle_tube_radius"] <= 0.007 and 0.025 <= p["handle_reach"] <= 0.040
    reach = a.visual_vertices[:, 0].max() - p["rim_radius"]
    assert 0.02 <= reach <= 0.047, "handle must stick out 25-40 mm from the body"
  for a in objects["bowl"]:
    v = a.visual_vertices
    r = _max_r(v)
    assert 0.06 <= r <= 0.11 + 1e-9
    assert 0.3 <= v[:, 2].max() / (2 * r) <= 0.5
  for a in objects["plate"]:
    v = a.visual_vertices
    r = _max_r(v)
    assert 0.08 - 1e-9 <= r <= 0.14 + 1e-9
    assert 0.015 <= v[:, 2].max() <= 0.03
    well = v[_max_r_mask(v, 0.0, 0.3 * r)][:, 2].max()
    assert v[:, 2].max() - well > 0.008, "the rim must rise above the well"
  for a in objects["sugarbowl"]:
    assert 0.04 <= a.params["body_radius"] <= 0.06
    assert a.visual_vertices[:, 2].max() > a.params["body_height"] + 0.01, "lid and knob"
  for a in objects["teapot"]:
    p = a.params
    assert 0.06 <= p["body_radius"] <= 0.09
    assert p["spout_tip_radius"] < p["spout_base_radius"], "the spout tapers"
    assert a.visual_vertices[:, 0].max() > p["body_radius"] + 0.03, "spout on +x"
    assert a.visual_vertices[:, 0].min() < -p["body_radius"] - 0.02, "handle on -x"
  assert any(a.params["ears"] for a in objects["sugarbowl"]) and not all(a.params["ears"] for a in objects["sugarbowl"])


def _max_r_mask(v, r0, r1):
  r = np.linalg.norm(v[:, :2], axis=1)
  return (r >= r0) & (r <= r1)


@pytest.mark.parametrize("category", CATEGORIES)
def test_collision_pieces_small_and_match_volume(objects, category):
  for a in objects[category]:
    assert all(4 <= len(p) <= 32 for p in a.pieces), [len(p) for p in a.pieces]
    assert len(a.pieces) <= (33 if category == "bowl" else 25)  # wide deep bowls take 16 sectors
    mesh_vol = trimesh.Trimesh(a.visual_vertices, a.visual_faces, process=False).volume
    ratio = piece_volumes(a).sum() / mesh_vol
    assert 0.9 <= ratio <= 1.1, f"{a.name}: pieces hold {ratio:.3f} x the mesh volume"
    # The collision shape follows the surface: no visual vertex is more than 5 mm outside it.
    assert _outside_distance(a.visual_vertices, a).max() < 0.005, a.name


@pytest.mark.parametrize("category", ["cup", "mug", "bowl", "plate"])
def test_cavity_stays_open(objects, category):
  for a in objects[category]:
    top = a.visual_vertices[:, 2].max()
    floor = a.params.get("base_thickness", a.params["wall"])
    z = np.linspace(floor + 0.004, top - 0.004, 6)
    probes = np.stack([np.zeros_like(z), np.zeros_like(z), z], -1)
    if category in ("bowl", "plate"):  # also off-axis, halfway to the rim, above the inner surface
      r = 0.4 * _max_r(a.visual_vertices)
      probes = np.concatenate([probes, [[r, 0.0, top - 0.002], [0.0, -r, top - 0.002]]])
    assert np.all(_outside_distance(probes, a) > 0), f"{a.name}: a piece fills the cavity"


def test_mass_and_friction(objects):
  for cat, objs in objects.items():
    _, (lo, hi), friction = CATEGORY_PHYSICS[cat]
    for a in objs:
      assert 0.1 <= lo <= a.mass <= hi <= 0.6
      assert a.friction == friction
    assert len({a.mass for a in objs}) > 1, "mass should follow the object's size"


def test_asset_roundtrip(tmp_path, objects):
  a = objects["teapot"][0]
  b = ObjectAsset.load(a.save(tmp_path / "t.npz"))
  assert b.name == a.name and b.mass == a.mass and b.params == a.params
  assert all(np.array_equal(p, q) for p, q in zip(a.pieces, b.pieces))


def _tilt_deg(quat):
  w, x, y, _ = quat
  return float(np.degrees(np.arccos(np.clip(1 - 2 * (x * x + y * y), -1, 1))))


@pytest.mark.parametrize("category", CATEGORIES)
def test_drop_comes_to_rest_upright(category):
  for seed in (0, 1):
    a = generate_object(category, seed, category)
    tilt = np.radians(3.0)  # a small tilt too: the object must right itself, not balance
    quat = (np.cos(tilt / 2), np.sin(tilt / 2), 0.0, 0.0)
    model = scene_spec(a, ObjectPose((0.0, 0.0, 0.01), quat), visual=False).compile()
    data = mujoco.MjData(model)
    for _ in range(int(1.5 / model.opt.timestep)):
      mujoco.mj_step(model, data)
    assert _tilt_deg(data.qpos[3:7]) < 10.0, f"{category} {seed} tipped over"
    assert abs(data.qpos[2]) < 0.003, f"{category} {seed} is not resting on the table (z={data.qpos[2]})"
    assert np.abs(data.qvel).max() < 0.05, f"{category} {seed} still moving"


def _tree_bytes(root):
  return {p.relative_to(root).as_posix(): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def test_same_seed_same_bytes_different_seed_different(tmp_path):
  a = generate_set(tmp_path / "a", 2, seed=7, name="t")
  b = generate_set(tmp_path / "b", 2, seed=7, name="t")
  c = generate_set(tmp_path / "c", 2, seed=8, name="t")
  ta, tb, tc = _tree_bytes(a.root), _tree_bytes(b.root), _tree_bytes(c.root)
  assert ta == tb
  assert ta.keys() == tc.keys()
  assert all(ta[k] != tc[k] for k in ta if k.startswith("objects/"))
  m = json.loads(ta["manifest.json"])
  for o in m["objects"]:
    assert hashlib.sha256(ta[o["path"]]).hexdigest() == o["sha256"]
  assert m["seed"] == 7 and m["generator_version"] and m["per_category"] == {c: 2 for c in CATEGORIES}


def test_vr101_splits(tmp_path):
  s = generate_standard_set("vr101", tmp_path / "vr101")
  assert len(s) == 101 and len(set(s.names())) == 101
  assert {c: len(s.names(category=c)) for c in CATEGORIES} == VR101_COUNTS
  splits = {sp: set(s.names(split=sp)) for sp in ("train", "val", "test")}
  assert [len(splits[k]) for k in ("train", "val", "test")] == [70, 10, 21]
  assert not (splits["train"] & splits["val"]) and not (splits["train"] & splits["test"]) \
      and not (splits["val"] & splits["test"])
  for c in CATEGORIES:
    for sp in splits:
      assert s.names(split=sp, category=c), f"{c} missing from {sp}"
  assert s.manifest["counts"]["train"] == 70 and s.manifest["seed"] == 101 and not s.manifest["missing_splits"]
  assert s.verify() == []
  e = s.entries[0]
  assert e.path.exists() and s.asset(e.name, verify=True).category == e.category
  # Re-running on an intact set rewrites nothing; a different set there is refused.
  mtime = (s.root / "manifest.json").stat().st_mtime_ns
  generate_standard_set("vr101", tmp_path / "vr101")
  assert (s.root / "manifest.json").stat().st_mtime_ns == mtime
  with pytest.raises(FileExistsError):
    generate_set(tmp_path / "vr101", 3, seed=1)


def test_small_sets_and_bad_counts(tmp_path):
  assert split_counts(3) == {"train": 1, "val": 1, "test": 1}
  assert split_counts(2) == {"train": 1, "val": 0, "test": 1}
  assert split_counts(1) == {"train": 1, "val": 0, "test": 0}
  assert split_counts(15) == {"train": 10, "val": 2, "test": 3}
  s = generate_set(tmp_path / "two", {"cup": 2, "mug": 3}, seed=0, name="two")
  assert s.names(split="val", category="cup") == [] and len(s.names(category="mug", split="val")) == 1
  assert s.manifest["missing_splits"] == {"cup": ["val"]}
  with pytest.raises(ValueError, match="unknown categories"):
    generate_set(tmp_path / "x", {"vase": 2}, seed=0)
  with pytest.raises(ValueError, match="seed"):
    generate_set(tmp_path / "x", 2, seed=-1)
  with pytest.raises(ValueError, match="split"):
    s.names(split="holdout")


def test_contact_sheet_draws_objects(tmp_path):
  s = generate_set(tmp_path / "s", 1, seed=3, name="s")
  out = draw_contact_sheet(s, tmp_path / "sheet.png", cell=96)
  from PIL import Image

  img = np.asarray(Image.open(out).convert("L"))
  assert img.shape[1] >= 96 * 3 and img.shape[0] >= 96
  mug = np.asarray(render_asset(s.asset("mug_000"), 96, azimuth_deg=-90.0, elevation_deg=0.0).convert("L"))
  ink = mug < 250
  assert 0.05 < ink.mean() < 0.9
  cols = np.flatnonzero(ink.any(0))
  rows = np.flatnonzero(ink.any(1))
  # Seen from the side with the handle on +x, the mug is wider than the body alone.
  a = s.asset("mug_000")
  assert (cols[-1] - cols[0]) / (rows[-1] - rows[0]) > 2 * a.params["rim_radius"] / a.visual_vertices[:, 2].max()


def test_cli_generate_list_sheet(tmp_path, capsys):
  out = tmp_path / "cli"
  assert cli_main(["objects", "generate", "--per-category", "1", "--seed", "2", "--out", str(out)]) == 0
  assert cli_main(["objects", "list", str(out)]) == 0
  text = capsys.readouterr().out
  assert "max_verts" in text and "teapot_000" in text and "# 7 objects" in text
  assert cli_main(["objects", "sheet", str(out), "--out", str(tmp_path / "s.png"), "--cell", "64"]) == 0
  assert (tmp_path / "s.png").stat().st_size > 1000
  assert cli_main(["objects", "list", str(tmp_path / "nothing")]) == 2
  with pytest.raises(SystemExit):
    cli_main(["objects", "generate", "--help"])
  assert "vr101" in capsys.readouterr().out
  assert ObjectSet.load(out).manifest["name"] == "pc1"


def test_a_directory_of_other_files_is_refused_and_an_interrupted_generation_is_taken_over(tmp_path):
  # A user's directory: generating there would mix the set with their files and delete their .npz.
  mine = tmp_path / "mine"
  (mine / "objects").mkdir(parents=True)
  (mine / "notes.txt").write_text("keep me")
  (mine / "objects" / "scan.npz").write_bytes(b"not ours")
  (mine / "objects" / "scan.ply").write_bytes(b"ply")
  for overwrite in (False, True):
    with pytest.raises(FileExistsError, match="not empty and holds no object set.*notes.txt.*objects/scan.ply"):
      generate_set(mine, {"cup": 1}, seed=0, overwrite=overwrite)
  assert sorted(p.name for p in mine.rglob("*")) == ["notes.txt", "objects", "scan.npz", "scan.ply"]
  afile = tmp_path / "afile"
  afile.write_text("x")
  with pytest.raises(FileExistsError, match="is a file, not a directory"):
    generate_set(afile, {"cup": 1}, seed=0)
  # A generation killed before its manifest left object files (and a writer's temporary file) only.
  whole = generate_set(tmp_path / "whole", {"cup": 2}, seed=0, name="t")
  cut = tmp_path / "cut"
  (cut / "objects").mkdir(parents=True)
  first = whole.entries[0].path
  (cut / "objects" / first.name).write_bytes(first.read_bytes())
  (cut / "objects" / f".{first.name}.abc.tmp").write_bytes(b"half")
  again = generate_set(cut, {"cup": 2}, seed=0, name="t")
  assert again.verify() == [] and _tree_bytes(cut) == _tree_bytes(whole.root)
