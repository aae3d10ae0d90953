"""Importing user meshes into a set: good files round-trip, bad files fail cleanly and change nothing."""

import sys
import types

import numpy as np
import pytest
import trimesh
from scipy.spatial import ConvexHull

from dggn_jax.cli import main as cli_main
from dggn_jax.objects import ObjectSet, generate_object, generate_set
from dggn_jax.objects.importer import import_meshes
from dggn_jax.scene import piece_volumes


@pytest.fixture()
def object_set(tmp_path):
  return generate_set(tmp_path / "set", {"cup": 1, "bottle": 1}, seed=0, name="base")


def _snapshot(root):
  return {p.relative_to(root).as_posix(): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def _cup_mesh():
  a = generate_object("cup", 5)
  return trimesh.Trimesh(a.visual_vertices, a.visual_faces, process=False)


def test_obj_cup_roundtrip_keeps_cavity_open(object_set, tmp_path):
  mesh = _cup_mesh()
  mesh.apply_translation([0.3, -0.2, 0.5])  # off-centre and floating: the importer re-centres
  path = tmp_path / "my cup.obj"
  mesh.export(path)
  s = import_meshes(object_set.root, [path], "cup", split="val")
  e = s.entry("my_cup")
  assert e.split == "val" and e.category == "cup" and e.source["kind"] == "import"
  assert ObjectSet.load(object_set.root).names(split="val", category="cup")[-1] == "my_cup"
  a = s.asset("my_cup", verify=True)
  v = a.visual_vertices
  assert abs(v[:, 2].min()) < 1e-9 and np.allclose(0.5 * (v[:, :2].min(0) + v[:, :2].max(0)), 0, atol=1e-9)
  m = trimesh.Trimesh(v, a.visual_faces, process=False)
  assert m.is_watertight and np.isclose(m.volume, mesh.volume, rtol=1e-6)
  assert all(len(p) <= 32 for p in a.pieces) and len(a.pieces) <= 24
  assert a.params["decomposition"] == "voxel"
  # The voxel split keeps the cavity empty (a single hull would fill it).
  probe = np.array([0.0, 0.0, 0.6 * v[:, 2].max()])
  for p in a.pieces:
    eq = ConvexHull(p).equations
    assert np.max(eq[:, :3] @ probe + eq[:, 3]) > 0
  ratio = piece_volumes(a).sum() / m.volume
  assert 0.8 < ratio < 2.0, ratio  # coarse but bounded: thin walls are 1-2 voxels thick


def test_stl_in_millimetres_needs_scale_then_imports_as_one_hull(object_set, tmp_path):
  box = trimesh.creation.box((60.0, 40.0, 500.0))  # 500 units: metres would be absurd
  path = tmp_path / "carton.stl"
  box.export(path)
  before = _snapshot(object_set.root)
  with pytest.raises(ValueError, match="--scale 0.001"):
    import_meshes(object_set.root, [path], "bottle")
  assert _snapshot(object_set.root) == before
  with pytest.raises(ValueError, match="does not fit the world grid"):
    import_meshes(object_set.root, [path], "bottle", scale=0.001)  # 0.5 m tall: above the grid
  box = trimesh.creation.box((60.0, 40.0, 250.0))
  box.export(path)
  s = import_meshes(object_set.root, [path], "bottle", scale=0.001, mass=0.3)
  a = s.asset("carton")
  assert np.allclose(np.ptp(a.visual_vertices, axis=0), [0.06, 0.04, 0.25])
  assert a.mass == 0.3 and len(a.pieces) == 1 and len(a.pieces[0]) == 8 and a.params["decomposition"] == "hull"
  assert s.entry("carton").split == "test"


def test_glb_scene_is_merged_and_y_up_turned(object_set, tmp_path):
  body = trimesh.creation.cylinder(radius=0.03, height=0.12, sections=24)
  body.apply_transform(trimesh.transformations.rotation_matrix(-np.pi / 2, [1, 0, 0]))  # axis along y
  cap = trimesh.creation.cylinder(radius=0.012, height=0.03, sections=16)
  cap.apply_transform(trimesh.transformations.rotation_matrix(-np.pi / 2, [1, 0, 0]))
  cap.apply_translation([0.0, 0.075, 0.0])
  path = tmp_path / "yup.glb"
  trimesh.Scene([body, cap]).export(path)
  s = import_meshes(object_set.root, [path], "bottle", up="y")
  a = s.asset("yup")
  ext = np.ptp(a.visual_vertices, axis=0)
  assert np.isclose(ext[2], 0.15, atol=1e-6) and np.isclose(ext[0], 0.06, atol=1e-3)


def test_flipped_faces_and_duplicate_vertices_are_repaired(object_set, tmp_path):
  box = trimesh.creation.box((0.05, 0.05, 0.08))
  v, f = box.vertices[box.faces].reshape(-1, 3), np.arange(36).reshape(-1, 3)  # unshared vertices
  f[:4] = f[:4, ::-1]  # four faces wound the wrong way
  path = tmp_path / "messy.ply"
  trimesh.Trimesh(v, f, process=False).export(path)
  a = import_meshes(object_set.root, [path], "cup").asset("messy")
  m = trimesh.Trimesh(a.visual_vertices, a.visual_faces, process=False)
  assert m.is_watertight and m.is_winding_consistent and np.isclose(m.volume, 0.05 * 0.05 * 0.08)
  assert len(a.visual_vertices) == 8


def _write_obj(path, v, f):
  lines = [f"v {x} {y} {z}" for x, y, z in v] + [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in f]
  path.write_text("\n".join(lines) + "\n")


@pytest.mark.parametrize("case", ["text", "txt_suffix", "empty", "nan", "huge", "open", "tiny", "missing"])
def test_bad_inputs_raise_and_leave_set_untouched(object_set, tmp_path, case):
  box = trimesh.creation.box((0.05, 0.05, 0.08))
  path = tmp_path / f"bad_{case}.obj"
  if case == "text":
    path.write_text("This is my shopping list:\nmilk\neggs\n")
  elif case == "txt_suffix":
    path = tmp_path / "notes.txt"
    path.write_text("v 0 0 0\n")
  elif case == "empty":
    path.write_bytes(b"")
  elif case == "nan":
    v = box.vertices.copy()
    v[3, 1] = np.nan
    _write_obj(path, v, box.faces)
  elif case == "huge":
    _write_obj(path, box.vertices * 1000.0, box.faces)  # 50 m across
  elif case == "open":
    tube = trimesh.creation.cylinder(radius=0.03, height=0.1, sections=32)
    keep = np.abs(tube.face_normals[:, 2]) < 0.5  # drop both caps: big holes
    _write_obj(path, tube.vertices, tube.faces[keep])
  elif case == "tiny":
    _write_obj(path, box.vertices * 0.01, box.faces)
  good = tmp_path / "good.stl"
  box.export(good)
  before = _snapshot(object_set.root)
  err = FileNotFoundError if case == "missing" else ValueError
  with pytest.raises(err):
    # A good file listed first must not be added either: all files are checked before writing.
    import_meshes(object_set.root, [good, path], "cup")
  assert _snapshot(object_set.root) == before


def test_name_clash_and_bad_arguments(object_set, tmp_path):
  box = trimesh.creation.box((0.05, 0.05, 0.08))
  path = tmp_path / "cup_000.stl"
  box.export(path)
  before = _snapshot(object_set.root)
  with pytest.raises(ValueError, match="already used"):
    import_meshes(object_set.root, [path], "cup")
  for bad in ("Vase", "my vase", "", "all", "vase\n"):  # lower-case, no table's total column
    with pytest.raises(ValueError, match="category"):
      import_meshes(object_set.root, [path], bad, names=["x"])
  with pytest.raises(ValueError, match="split"):
    import_meshes(object_set.root, [path], "cup", split="holdout", names=["x"])
  assert _snapshot(object_set.root) == before
  s = import_meshes(object_set.root, [path], "cup", replace=True)
  assert s.entry("cup_000").source["kind"] == "import" and len(s) == 2


def test_a_category_of_ones_own(object_set, tmp_path):
  """Meshes may bring a category of their own: it is kept, gets the generic physics, and tables
  list it after the generated categories."""
  from dggn_jax.evaluate import category_percent
  from dggn_jax.objects.asset import category_order
  box = trimesh.creation.box((0.04, 0.06, 0.12))
  path = tmp_path / "drill.stl"
  box.export(path)
  s = import_meshes(object_set.root, [path], "power_drill")
  a = s.asset("drill")
  assert s.entry("drill").category == a.category == "power_drill" and s.names(category="power_drill") == ["drill"]
  assert a.mass == pytest.approx(600.0 * 0.04 * 0.06 * 0.12, abs=1e-4) and a.friction == 0.6  # OTHER_PHYSICS
  assert category_order(["power_drill", "all", "cup", "apple", "bottle", "cup"]) == ["bottle", "cup", "apple",
                                                                                     "power_drill"]
  row = category_percent(np.array([1.0, 0.0, 1.0, 1.0]), np.array(["power_drill", "cup", "cup", "apple"]))
  assert list(row) == ["cup", "apple", "power_drill", "all"] and row["cup"] == 50.0 and row["all"] == 75.0


def test_the_files_colour_is_the_objects(object_set, tmp_path):
  red = trimesh.creation.box((0.05, 0.07, 0.10))
  red.visual.face_colors = [200, 30, 30, 255]
  red.export(tmp_path / "red.ply")
  red.export(tmp_path / "red_glb.glb")
  trimesh.creation.box((0.05, 0.07, 0.10)).export(tmp_path / "plain.stl")
  s = import_meshes(object_set.root, [tmp_path / "red.ply", tmp_path / "red_glb.glb", tmp_path / "plain.stl"], "cup")
  for name in ("red", "red_glb"):
    assert s.asset(name).rgba == pytest.approx((200 / 255, 30 / 255, 30 / 255, 1.0), abs=1e-4)
  from dggn_jax.objects.generators import PALETTE
  assert s.asset("plain").rgba == pytest.approx((*PALETTE["cup"][0], 1.0)) and s.asset("plain").params["file_color"] is None


def test_import_into_a_new_directory_makes_a_set_of_ones_own(tmp_path, capsys):
  box = trimesh.creation.box((0.05, 0.07, 0.10))
  good, bad = tmp_path / "carton.stl", tmp_path / "notes.txt"
  box.export(good)
  bad.write_text("not a mesh")
  target = tmp_path / "mine"
  with pytest.raises(ValueError, match="notes.txt"):
    import_meshes(target, [good, bad], "soap_box")
  assert not target.exists()  # a bad file leaves no half-made set behind
  assert cli_main(["objects", "import", str(good), "--set", str(target), "--category", "soap_box"]) == 0
  out = capsys.readouterr().out
  assert "created the object set 'mine'" in out and "no train and no val objects yet" in out
  s = ObjectSet.load(target)
  assert s.names() == ["carton"] and s.manifest["counts"]["test"] == 1 and s.manifest["per_category"] == {}
  s = import_meshes(target, [good], "soap_box", names=["carton_b"], split="train")
  assert [e.split for e in s.entries] == ["test", "train"]
  other = tmp_path / "other"
  other.mkdir()
  (other / "readme.md").write_text("my notes")
  with pytest.raises(FileNotFoundError, match="not an object set"):  # a directory of other files is no set
    import_meshes(other, [good], "soap_box")


def test_sheet_of_a_category_the_set_lacks_names_its_categories(object_set, tmp_path, capsys):
  out = tmp_path / "sheet.png"
  assert cli_main(["objects", "sheet", str(object_set.root), "--out", str(out), "--category", "vase"]) == 2
  err = capsys.readouterr().err
  assert "no objects of category 'vase'" in err and "(its categories: bottle, cup)" in err and not out.exists()


def test_an_object_that_falls_over_is_refused_or_laid_on_its_stable_face(object_set, tmp_path):
  """Every scene stands its object on its base, so an import must come to rest upright when dropped:
  a box exported tipped onto an edge falls over (refused, with --rest stable named), --rest stable lays
  it on its largest face; a capsule rolls either way (refused)."""
  box = trimesh.creation.box((0.03, 0.08, 0.12))
  box.apply_transform(trimesh.transformations.rotation_matrix(np.radians(35.0), [1.0, 0.0, 0.0]))
  tipped = tmp_path / "tipped.stl"
  box.export(tipped)
  capsule = tmp_path / "capsule.stl"
  trimesh.creation.capsule(height=0.08, radius=0.03, count=[16, 16]).export(capsule)
  before = _snapshot(object_set.root)
  with pytest.raises(ValueError, match="does not come to rest upright .*fell over.*--rest stable"):
    import_meshes(object_set.root, [tipped], "cup")
  with pytest.raises(ValueError, match="on its most stable face.*may roll"):
    import_meshes(object_set.root, [capsule], "cup", rest="stable")
  tall = tmp_path / "tall.stl"  # within the importer's size limit, but dropped it starts above the grid
  trimesh.creation.cylinder(radius=0.03, height=0.358, sections=16).export(tall)
  with pytest.raises(ValueError, match="leaves the scenes' world grid .*start pose outside the grid.*--scale"):
    import_meshes(object_set.root, [tall], "bottle")
  with pytest.raises(ValueError, match="rest must be one of base, stable"):
    import_meshes(object_set.root, [tipped], "cup", rest="sideways")
  assert _snapshot(object_set.root) == before
  a = import_meshes(object_set.root, [tipped], "cup", rest="stable").asset("tipped")
  # Lying on its 8 x 12 cm face (turned about z as trimesh's pose has it): 3 cm tall, half-diagonal radius.
  assert np.ptp(a.visual_vertices[:, 2]) == pytest.approx(0.03, abs=1e-6)  # STL stores float32
  assert a.params["radius"] == pytest.approx(np.hypot(0.04, 0.06), abs=1e-6)
  assert a.params["rest"] == "stable"


def test_coacd_path_uses_cache(object_set, tmp_path, monkeypatch):
  calls = []

  def run_coacd(mesh, threshold, max_convex_hull):
    calls.append(threshold)
    v = np.asarray(mesh.vertices)
    mid = 0.5 * (v[:, 2].min() + v[:, 2].max())  # two halves of the box, cut at mid-height
    lower, upper = v.copy(), v.copy()
    lower[:, 2], upper[:, 2] = np.minimum(v[:, 2], mid), np.maximum(v[:, 2], mid)
    return [(lower, None), (upper, None)]

  fake = types.SimpleNamespace(Mesh=lambda vertices, faces: types.SimpleNamespace(vertices=vertices, faces=faces),
                               run_coacd=run_coacd)
  monkeypatch.setitem(sys.modules, "coacd", fake)
  box = trimesh.creation.box((0.05, 0.05, 0.08))
  path = tmp_path / "block.obj"
  box.export(path)
  s = import_meshes(object_set.root, [path], "cup", coacd=True)
  assert s.entry("block").source["decomposition"] == "coacd" and len(s.asset("block").pieces) == 2
  cache = list((object_set.root / "cache" / "coacd").glob("*.npz"))
  assert len(cache) == 1 and calls == [0.05]
  import_meshes(object_set.root, [path], "cup", coacd=True, names=["block2"])
  assert calls == [0.05], "the second import must come from the cache"


def test_coacd_missing_gives_install_hint(object_set, tmp_path, monkeypatch):
  monkeypatch.setitem(sys.modules, "coacd", None)  # makes `import coacd` fail
  box = trimesh.creation.box((0.05, 0.05, 0.08))
  path = tmp_path / "block.obj"
  box.export(path)
  with pytest.raises(ValueError, match="pip install"):
    import_meshes(object_set.root, [path], "cup", coacd=True)


def test_cli_import(object_set, tmp_path, capsys):
  box = trimesh.creation.box((60.0, 40.0, 100.0))
  path = tmp_path / "brick.stl"
  box.export(path)
  assert cli_main(["objects", "import", str(path), "--set", str(object_set.root), "--category", "cup",
                   "--scale", "0.001", "--split", "train"]) == 0
  assert "added brick" in capsys.readouterr().out
  assert ObjectSet.load(object_set.root).entry("brick").split == "train"
  assert cli_main(["objects", "import", str(path), "--set", str(object_set.root), "--category", "cup"]) == 2
  assert "already used" in capsys.readouterr().err


def test_an_object_too_heavy_for_the_hand_is_imported_with_a_note(object_set, tmp_path, capsys):
  from dggn_jax.sim.gripper import GripperSpec
  hand = GripperSpec()
  # 2 pads x 40 N x friction 0.8 / 9.81 m/s^2: what holds the object against gravity, at most.
  assert hand.max_held_mass() == pytest.approx(2 * 0.8 * 40.0 / 9.81)
  assert hand.max_held_mass(object_friction=1.2) == pytest.approx(2 * 1.2 * 40.0 / 9.81)  # the larger of the pair
  path = tmp_path / "anvil.stl"
  trimesh.creation.box((0.06, 0.06, 0.08)).export(path)
  assert cli_main(["objects", "import", str(path), "--set", str(object_set.root), "--category", "cup",
                   "--mass", "50"]) == 0
  out = capsys.readouterr().out
  assert "added anvil" in out and "note: anvil weighs 50 kg, more than the standard hand can hold" in out \
      and "6.5 kg at most" in out
  path2 = tmp_path / "feather.stl"
  trimesh.creation.box((0.06, 0.06, 0.08)).export(path2)
  assert cli_main(["objects", "import", str(path2), "--set", str(object_set.root), "--category", "cup",
                   "--mass", "0.3"]) == 0
  assert "note: feather" not in capsys.readouterr().out
