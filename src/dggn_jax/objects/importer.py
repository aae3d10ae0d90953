"""Import user meshes (OBJ / STL / PLY / GLB / glTF / OFF, via trimesh) into an object set.

Each file goes through: read (scene geometry merged into one mesh, transforms applied) -> checks
(non-empty, finite, plausible size: a mesh over 2 m across is almost surely in millimetres, so we
stop and ask for ``scale``) -> optional y-up to z-up turn -> scale -> repair (merge duplicate
vertices, drop degenerate / duplicate faces, fix winding and outward normals, fill small holes) ->
must then be watertight with positive volume -> optionally turned onto its most probable stable
face (``rest="stable"``) -> re-centre (bounding-box centre on the z axis, base at z = 0) -> must fit
the world grid -> collision pieces -> must come to rest upright when dropped on the table, as every
scene stands its object (``scenes.sample_scene``, the render stage's own test; a capsule on its end
falls over) -> ``ObjectAsset`` added to the set, coloured by the file's main colour (vertex, face or
material colours) where it has one, else by its category's.

Collision pieces, default (no extra dependency): the hull, reduced to <= 32 vertices, when the mesh
fills >= 90% of its hull; otherwise the voxel split of ``decompose.py``. With ``coacd=True`` the
optional ``coacd`` package (``pip install dggn_jax[coacd]``) decomposes instead; its result is cached
under ``<set>/cache/coacd/<sha256 of mesh + settings>.npz``.

All files are checked and prepared before anything is written, so one bad file leaves the set as
it was; each object file is written before the manifest, which is replaced atomically.
"""

from __future__ import annotations

import hashlib
import os
import re
from pathlib import Path

import numpy as np

from dggn_jax.io import atomic_write_npz
from dggn_jax.objects.asset import ObjectAsset, check_category
from dggn_jax.objects.decompose import convex_or_voxel_pieces
from dggn_jax.objects.generators import CATEGORY_PHYSICS, MAX_RADIUS, OTHER_PALETTE, OTHER_PHYSICS, PALETTE
from dggn_jax.objects.meshing import signed_volume
from dggn_jax.objects.pieces import MAX_PIECE_VERTICES, simplify_hull
from dggn_jax.objects.sets import SPLITS, ObjectSet, can_create, check_name

MESH_SUFFIXES = (".obj", ".stl", ".ply", ".glb", ".gltf", ".off")
MAX_EXTENT_UNSCALED = 2.0  # metres; beyond this the file is probably in mm or cm
MIN_EXTENT = 0.01  # metres; smaller than a thimble: probably wrong units (or a broken file)
MAX_HEIGHT = 0.36  # the world grid's height (dggn_jax.rig.DEFAULT_GRID)


def _file_color(mesh) -> tuple[float, float, float] | None:
  """The file's main colour (RGB in 0-1: the commonest vertex or face colour, or the material's) if
  it defines any, else None."""
  vis = mesh.visual
  try:
    if vis.kind == "texture":
      c = vis.material.main_color
    elif vis.kind in ("vertex", "face"):
      c = vis.main_color
    else:
      return None
  except (AttributeError, ValueError, IndexError):  # materials without a colour
    return None
  c = np.asarray(c, np.float64).ravel()
  if c.size < 3 or not np.all(np.isfinite(c[:3])):
    return None
  return tuple(round(float(x) / 255.0, 4) for x in np.clip(c[:3], 0, 255))


def _read(path: Path):
  """(vertices, faces, the file's main colour or None) of one mesh file, checked."""
  import trimesh

  if not path.exists():
    raise FileNotFoundError(f"no mesh file at {path}")
  if not path.is_file():
    raise ValueError(f"{path} is not a file")
  if path.suffix.lower() not in MESH_SUFFIXES:
    raise ValueError(f"{path}: unsupported file type {path.suffix!r}; use one of {', '.join(MESH_SUFFIXES)}")
  if path.stat().st_size == 0:
    raise ValueError(f"{path} is empty (0 bytes)")
  try:
    mesh = trimesh.load(str(path), force="mesh", process=False)
  except Exception as e:  # trimesh raises many types for malformed files
    raise ValueError(f"{path} could not be read as a mesh: {type(e).__name__}: {e}") from e
  if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0 or len(mesh.vertices) < 4:
    raise ValueError(f"{path} holds no triangle mesh (no faces found); is it really a mesh file?")
  v = np.asarray(mesh.vertices, np.float64)
  if not np.all(np.isfinite(v)):
    raise ValueError(f"{path}: {int((~np.isfinite(v)).any(1).sum())} vertices are NaN or infinite; "
                     "fix the export")
  return v, np.asarray(mesh.faces, np.int64), _file_color(mesh)


def _repair(v: np.ndarray, f: np.ndarray, where: str):
  import trimesh

  mesh = trimesh.Trimesh(v, f, process=True, validate=True)  # merges duplicate vertices
  mesh.update_faces(mesh.nondegenerate_faces())
  mesh.update_faces(mesh.unique_faces())
  mesh.remove_unreferenced_vertices()
  trimesh.repair.fix_normals(mesh, multibody=True)
  if not mesh.is_watertight:
    trimesh.repair.fill_holes(mesh)
    trimesh.repair.fix_normals(mesh, multibody=True)
  if not mesh.is_watertight:
    edges = mesh.edges_sorted
    _, counts = np.unique(edges, axis=0, return_counts=True)
    raise ValueError(f"{where}: not watertight after repair ({int((counts == 1).sum())} open edges); "
                     "close the holes in a mesh editor (e.g. Blender's 3D-print toolbox) and retry")
  if mesh.volume <= 0:
    raise ValueError(f"{where}: encloses no positive volume after repair; is it a closed solid?")
  return np.asarray(mesh.vertices, np.float64), np.asarray(mesh.faces, np.int32)


RESTS = ("base", "stable")


def _stable_face_down(v: np.ndarray, f: np.ndarray) -> np.ndarray:
  """``v`` turned onto the mesh's most probable stable face (trimesh's quasi-static estimate from
  the hull and the centre of mass; deterministic, ties to the first)."""
  import trimesh
  transforms, probs = trimesh.poses.compute_stable_poses(trimesh.Trimesh(v, f, process=False))
  return v @ np.asarray(transforms[int(np.argmax(probs))])[:3, :3].T


def prepare_mesh(path: str | os.PathLike, *, scale: float | None = None, up: str = "z",
                 rest: str = "base") -> tuple[np.ndarray, np.ndarray, dict]:
  """Read, check, scale, repair and re-centre one mesh file; returns (vertices, faces, report).
  ``rest``: "base" keeps the file's orientation (after ``up``); "stable" turns the mesh onto its
  most probable stable face."""
  path = Path(path)
  if up not in ("z", "y"):
    raise ValueError(f"up must be 'z' or 'y', got {up!r}")
  if rest not in RESTS:
    raise ValueError(f"rest must be one of {', '.join(RESTS)}, got {rest!r}")
  v, f, color = _read(path)
  if up == "y":
    v = v @ np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])  # (x, y, z) -> (x, -z, y)
  extent = float(np.ptp(v, axis=0).max())
  if scale is None:
    if extent > MAX_EXTENT_UNSCALED:
      raise ValueError(f"{path}: the mesh is {extent:.3g} units across; objects are read in metres, so "
                       f"this is probably millimetres: pass --scale 0.001 (or 0.01 for centimetres)")
    if extent < MIN_EXTENT:
      raise ValueError(f"{path}: the mesh is only {extent:.3g} m across; pass --scale to give its size "
                       "in metres")
    scale = 1.0
  if not (np.isfinite(scale) and scale > 0):
    raise ValueError(f"scale must be a positive number, got {scale}")
  v = v * scale
  extent = extent * scale
  if extent > MAX_EXTENT_UNSCALED or extent < MIN_EXTENT:
    raise ValueError(f"{path}: after scale {scale:g} the mesh is {extent:.3g} m across; everyday objects "
                     "are 0.01-0.3 m: check --scale")
  v, f = _repair(v, f, str(path))
  if rest == "stable":
    v = _stable_face_down(v, f)
  lo, hi = v.min(0), v.max(0)
  v = v - np.array([0.5 * (lo[0] + hi[0]), 0.5 * (lo[1] + hi[1]), lo[2]])
  radius = float(np.linalg.norm(v[:, :2], axis=1).max())
  height = float(v[:, 2].max())
  if radius > MAX_RADIUS or height > MAX_HEIGHT:
    fit = min(MAX_RADIUS / radius, MAX_HEIGHT / height)
    raise ValueError(f"{path}: {2 * radius:.3f} m wide / {height:.3f} m tall does not fit the world grid "
                     f"(radius <= {MAX_RADIUS} m, height <= {MAX_HEIGHT} m); pass --scale {scale * fit * 0.95:.4g} "
                     "or smaller")
  return v, f, {"file": path.name, "scale": float(scale), "up": up, "rest": rest, "radius": radius,
                "height": height, "file_color": color}


IMPORT_SCENES = 3  # scenes drawn at import, each up to SettleConfig.max_tries drops, all of which must rest


def check_rests_upright(asset: ObjectAsset, path: Path, rest: str, up: str = "z") -> None:
  """Raise ValueError unless ``asset`` comes to rest upright when dropped on the table, by the test
  every scene of the render stage applies (``scenes.sample_scene``), for IMPORT_SCENES scenes: an
  object that falls over (or does not fit) is refused here, with advice, rather than failing the
  render stage later. (A marginal object may still fail a later scene's 20 drops.)"""
  from dggn_jax.scenes import GRID_REASONS, NoStableScene, sample_scene
  rng = np.random.default_rng(0)
  try:
    for _ in range(IMPORT_SCENES):
      sample_scene(asset, rng)
  except NoStableScene as e:
    why = "; ".join(e.reasons)
    if all(r in GRID_REASONS for r in e.reasons):
      raise ValueError(f"{path}: dropped on the table the object leaves the scenes' world grid ({why}); "
                       "make it smaller with --scale") from None
    if rest == "base":
      turn = "re-orient the file" + (" (or --up y for a y-up file)" if up == "z" else "")
      raise ValueError(f"{path}: dropped on the table standing as the file has it, the object does not come "
                       f"to rest upright ({why}); every scene stands its object on its base: pass --rest stable "
                       f"to turn it onto its most stable face, or {turn}") from None
    raise ValueError(f"{path}: dropped on the table on its most stable face, the object does not come to rest "
                     f"upright ({why}): it may roll (a sphere, a capsule) or balance on an edge; give it a flat "
                     "face to stand on") from None


def _mesh_hash(v: np.ndarray, f: np.ndarray, settings: str) -> str:
  h = hashlib.sha256()
  h.update(np.ascontiguousarray(v, np.float64).tobytes())
  h.update(np.ascontiguousarray(f, np.int64).tobytes())
  h.update(settings.encode())
  return h.hexdigest()


def coacd_pieces(v: np.ndarray, f: np.ndarray, cache_dir: Path, *, threshold: float = 0.05,
                 max_pieces: int = 24) -> list[np.ndarray]:
  """Pieces by CoACD (optional dependency), each reduced to <= 32 vertices; cached by mesh hash."""
  key = _mesh_hash(v, f, f"coacd threshold={threshold} max={max_pieces} maxv={MAX_PIECE_VERTICES}")
  cached = cache_dir / f"{key}.npz"
  if cached.exists():
    with np.load(cached) as z:
      return list(np.split(z["piece_vertices"], np.cumsum(z["piece_sizes"])[:-1]))
  try:
    import coacd
  except ImportError as e:
    raise ValueError("--coacd needs the optional 'coacd' package: pip install 'dggn_jax[coacd]' "
                     "(or drop --coacd to use the built-in decomposition)") from e
  parts = coacd.run_coacd(coacd.Mesh(np.asarray(v, np.float64), np.asarray(f, np.int64)),
                          threshold=threshold, max_convex_hull=max_pieces)
  pieces = [simplify_hull(np.asarray(pv, np.float64), MAX_PIECE_VERTICES) for pv, _ in parts if len(pv) >= 4]
  if not pieces:
    raise ValueError("CoACD returned no pieces for this mesh")
  atomic_write_npz(cached, piece_vertices=np.concatenate(pieces),
                   piece_sizes=np.array([len(p) for p in pieces], np.int32))
  return pieces


def default_name(path: str | os.PathLike) -> str:
  stem = re.sub(r"[^A-Za-z0-9_.-]", "_", Path(path).stem).strip("._-") or "mesh"
  return check_name(stem[:64] if stem[0].isalnum() else f"m{stem}"[:64])


def import_meshes(set_dir: str | os.PathLike, paths, category: str, *, split: str = "test",
                  scale: float | None = None, up: str = "z", names: list[str] | None = None,
                  mass: float | None = None, coacd: bool = False, replace: bool = False,
                  max_pieces: int = 24, rest: str = "base") -> ObjectSet:
  """Add mesh files to the set at ``set_dir`` as objects of ``category`` in ``split``; a directory
  that does not exist yet becomes a new set of these objects alone.

  scale: multiply coordinates by this (0.001 for mm files); None accepts files already in metres.
  mass: kg; default = the category's effective density x volume, clipped (see generators).
  rest: "base" (as the file stands, after ``up``) or "stable" (turned onto its most stable face).
  Returns the updated set. Raises ValueError (set untouched) for any unusable file.
  """
  paths = [Path(p) for p in ([paths] if isinstance(paths, (str, os.PathLike)) else paths)]
  if not paths:
    raise ValueError("no mesh files given")
  check_category(category)
  if split not in SPLITS:
    raise ValueError(f"split must be one of {', '.join(SPLITS)}, got {split!r}")
  if names is not None and len(names) != len(paths):
    raise ValueError(f"got {len(names)} names for {len(paths)} files")
  if mass is not None and not (np.isfinite(mass) and mass > 0):
    raise ValueError(f"mass must be a positive number of kg, got {mass}")
  # A new set is made once every file has passed, so a bad file leaves no set behind.
  object_set = None if can_create(Path(set_dir)) else ObjectSet.load(set_dir)
  existing = object_set.names() if object_set is not None else []
  names = [check_name(n) for n in names] if names is not None else [default_name(p) for p in paths]
  clashes = sorted({n for n in names if names.count(n) > 1} | ({n for n in names} & set(existing) if not replace else set()))
  if clashes:
    raise ValueError(f"object names already used in {set_dir} or repeated: {clashes}; pass names / --name "
                     "or --replace")
  density, (m_lo, m_hi), friction = CATEGORY_PHYSICS.get(category, OTHER_PHYSICS)
  prepared = []
  for p, name in zip(paths, names):
    v, f, report = prepare_mesh(p, scale=scale, up=up, rest=rest)
    volume = signed_volume(v, f)
    if coacd:
      pieces, method = coacd_pieces(v, f, Path(set_dir) / "cache" / "coacd", max_pieces=max_pieces), "coacd"
    else:
      pieces, method = convex_or_voxel_pieces(v, f, volume, max_pieces=max_pieces)
    m = float(mass) if mass is not None else float(np.clip(density * volume, m_lo, m_hi))
    sha = hashlib.sha256(p.read_bytes()).hexdigest()
    rgb = report["file_color"] or PALETTE.get(category, OTHER_PALETTE)[0]  # the file's colour, else the category's
    asset = ObjectAsset(name=name, category=category, visual_vertices=v, visual_faces=f, pieces=tuple(pieces),
                        mass=round(m, 4), friction=friction, rgba=(*rgb, 1.0),
                        params={**report, "volume": volume, "decomposition": method})
    check_rests_upright(asset, p, rest, up)
    prepared.append((asset, {"kind": "import", "file": p.name, "file_sha256": sha, "scale": report["scale"],
                             "up": up, "rest": rest, "decomposition": method}))
  if object_set is None:
    object_set = ObjectSet.create(set_dir)
  for asset, source in prepared:
    object_set = object_set.add(asset, split=split, source=source, replace=replace)
  return object_set
