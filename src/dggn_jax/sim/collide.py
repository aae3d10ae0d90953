"""MJX collisions with a scene's convex pieces merged into one call per collision function.

MJX's JAX collision driver (``mujoco.mjx._src.collision_driver.collision``) runs one collision
function per (geom types, mesh ids, condim): every distinct mesh gets its own call, because the
convex routines take the mesh's vertex, face and edge arrays as static shapes. An object made of
33 convex pieces, touched by the table and two fingers, is 66 small calls per physics step, each
vmapped over one or two geom pairs: on a GPU that is kernel launches and little work.

When pieces' convex data have equal shapes (``trial.make_mjx_trial`` rounds every hull's vertex,
face and edge counts up to a multiple of ``PAD_QUANTUM`` by repeating last rows, which no
collision routine's max / arg-max / min can tell from the original), their pairs go through one
vmapped call, the mesh data gathered per pair instead of broadcast. ``merged_collisions()`` swaps
MJX's ``collision`` and ``make_condim`` for the two below while a trial is built and traced:

* keys are merged only where that is exact: same geom types and condim, same non-mesh data ids,
  equal convex shapes; a model with height fields or SDFs, or with ``max_contact_points`` set,
  runs MJX's own driver;
* contacts come out in MJX's order (each merged call is split back per key), so the constraint
  rows, and with them the solver's arithmetic, are the ones MJX would build. Tested: the same
  pairs, distances and frames as MJX's driver; the same labels;
* ``max_geom_pairs`` (MJX's bounding-sphere broad phase) applies to a whole merged class: the N
  nearest of all its pairs (MJX applies it per key, where a key here has one or two pairs);
* ``TrialSettings.max_plane_pairs`` (ours, the model numeric ``PLANE_PAIRS``) does the same for a
  plane's class: the N pieces whose bounding spheres reach lowest towards the plane.
"""

from __future__ import annotations

import contextlib
import inspect
from typing import Iterator

import jax
import numpy as np
from jax import numpy as jp
from mujoco.mjx._src import collision_driver as _driver
from mujoco.mjx._src import forward as _forward
from mujoco.mjx._src import mesh as _mesh
from mujoco.mjx._src.collision_types import ConvexInfo, GeomInfo
from mujoco.mjx._src.types import GeomType

from dggn_jax.sim.settings import PLANE_PAIRS

_CONVEX_FIELDS = ("vert", "face", "face_normal", "edge", "edge_face_normal")
PAD_QUANTUM = 8  # hull vertex, face and edge counts are padded to multiples of this
_UNMERGED = {int(GeomType.HFIELD), int(getattr(GeomType, "SDF", 8))}


def round_up(n: int, q: int = PAD_QUANTUM) -> int:
  return -(-int(n) // q) * q


def hulls(model) -> tuple:
  """An MJX model's convex hulls (``mesh_convex``), one per mesh (None where it has none)."""
  return model._impl.mesh_convex


def with_hulls(model, new_hulls):
  return model.replace(_impl=model._impl.replace(mesh_convex=tuple(new_hulls)))


def _pad_rows(x, n: int) -> np.ndarray:
  x = np.asarray(x)
  if x.shape[0] == n:
    return x
  return np.concatenate([x, np.repeat(x[-1:], n - x.shape[0], axis=0)])


def pad_hull(c, nvert: int, nface: int, width: int, nedge: int):
  """Hull ``c`` with its vertex, face (+ normal) and edge rows padded to the given counts by
  repeating the last row, and face polygons widened to ``width`` corners by repeating the last."""
  if hull_size(c) == (nvert, nface, width, nedge):
    return c
  face = np.asarray(c.face)
  if face.shape[1] < width:
    face = np.pad(face, ((0, 0), (0, width - face.shape[1]), (0, 0)), mode="edge")
  pad = lambda x, n: jp.asarray(_pad_rows(x, n))  # device arrays, as mjx.put_model makes them
  return c.replace(vert=pad(c.vert, nvert), face=pad(face, nface), face_normal=pad(c.face_normal, nface),
                   edge=pad(c.edge, nedge), edge_face_normal=pad(c.edge_face_normal, nedge))


def hull_size(c) -> tuple[int, int, int, int]:
  """(vertices, faces, face width, edges) of a hull."""
  return (int(c.vert.shape[0]), int(c.face.shape[0]), int(c.face.shape[1]), int(c.edge.shape[0]))


def rounded_hulls(model):
  """The MJX model with every hull's vertex, face and edge counts padded up to a multiple of
  ``PAD_QUANTUM`` (face widths as they are): pieces of similar sizes then have equal shapes and
  share a merged collision call. Padding all of them to the largest would cost more than it saves
  (measured on CPU, a 25-piece bowl: one 12-corner bottom face widened every piece's faces)."""
  def rounded(c):
    v, f, w, e = hull_size(c)
    return pad_hull(c, round_up(v), round_up(f), w, round_up(e))
  return with_hulls(model, [None if c is None else rounded(c) for c in hulls(model)])


def _raw(func):
  """(per-pair function, contacts per pair) inside one of MJX's ``collider``-wrapped functions."""
  free = inspect.getclosurevars(func).nonlocals
  if "collision_fn" not in free or "ncon" not in free:
    raise RuntimeError(f"MJX's collision function {getattr(func, '__name__', func)} is not the "
                       "collider wrapper this module was written for (mujoco-mjx 3.3-3.17)")
  return free["collision_fn"], int(free["ncon"])


def _class_key(m, key):
  """Keys of one class can share a call: same function, condim, and per side either the same
  non-mesh data id or convex data of equal shapes. Other keys are classes of their own."""
  types = tuple(int(t) for t in key.types)
  if set(types) & _UNMERGED or int(GeomType.MESH) not in types:
    return ("alone", key)
  sides = []
  for t, did in zip(types, key.data_ids):
    if t == int(GeomType.MESH):
      c = hulls(m)[int(did)]
      sides.append(("mesh",) + tuple(np.shape(getattr(c, f)) for f in _CONVEX_FIELDS))
    else:
      sides.append(("id", int(did)))
  return ("merged", types, int(key.condim), tuple(sides))


def _mjx_driver_only(m) -> bool:
  """MJX's own driver runs (and sizes the contacts): a model with height fields or SDFs, or with
  ``max_contact_points`` set."""
  return (_driver._numeric(m, "max_contact_points") > -1
          or bool(set(int(t) for t in np.asarray(m.geom_type)) & _UNMERGED))


def _classes(m, keys) -> list[list]:
  """The keys (in MJX's order) gathered into classes, classes in order of their first key."""
  out: dict = {}
  for key in keys:
    out.setdefault(_class_key(m, key), []).append(key)
  return list(out.values())


def _cap(m, keys, npairs: int) -> int:
  """Pairs a class runs its function on: all, or its nearest few. Mesh classes: the
  ``max_geom_pairs`` nearest (MJX's bounding-sphere broad phase, applied here to the whole
  class); plane classes: the ``PLANE_PAIRS`` nearest to the plane (see ``_gaps``); height
  fields: all."""
  types = set(int(t) for t in keys[0].types)
  if int(GeomType.HFIELD) in types:
    return npairs
  k = _driver._numeric(m, PLANE_PAIRS if int(GeomType.PLANE) in types else "max_geom_pairs")
  if k < 0 or npairs <= k:
    return npairs
  return int(k)


def _gaps(m, d, keys, geom):
  """Lower bounds on the pairs' distances, for the broad phase: bounding spheres' gap, or for a
  plane (always the first geom of its pairs) the signed height of the other geom's bounding
  sphere above it."""
  g1, g2 = geom.T
  if int(keys[0].types[0]) == int(GeomType.PLANE):
    normal = d.geom_xmat[g1][:, :, 2]
    return jp.sum(normal * (d.geom_xpos[g2] - d.geom_xpos[g1]), axis=-1) - m.geom_rbound[g2]
  gap = jax.vmap(jp.linalg.norm)(d.geom_xpos[g2] - d.geom_xpos[g1])
  return gap - (m.geom_rbound[g1] + m.geom_rbound[g2])


def make_condim(m, impl=None) -> np.ndarray:
  """Contact dims as ``collision`` below emits them (MJX's ``make_condim`` for merged classes)."""
  if _mjx_driver_only(m):
    return _ORIGINAL_CONDIM(m) if impl is None else _ORIGINAL_CONDIM(m, impl)
  if m.opt.disableflags & _driver.DisableBit.CONTACT:
    return np.empty(0, dtype=int)
  groups = _driver._geom_groups(m)
  counts: dict = {}
  for keys in _classes(m, list(groups)):
    n = _cap(m, keys, sum(len(groups[k]) for k in keys))
    ncon = _driver._COLLISION_FUNC[keys[0].types].ncon
    counts[int(keys[0].condim)] = counts.get(int(keys[0].condim), 0) + ncon * n
  return np.array(sum(([c] * counts[c] for c in sorted(counts)), []), dtype=int)


def _concat(trees):
  return jax.tree_util.tree_map(lambda *x: jp.concatenate(x), *trees)


def _take(tree, idx):
  return jax.tree_util.tree_map(lambda x: x[idx], tree)


def _run(m, d, keys, geom, data_ids, meshes):
  """One vmapped call of the keys' collision function over the pairs ``geom`` (P, 2), the mesh
  data of pair p taken from mesh ``data_ids[side][p]`` (one of the sorted ids ``meshes[side]``);
  returns (dist, pos, frame), ncon per pair."""
  key0 = keys[0]
  fn, ncon = _raw(_driver._COLLISION_FUNC[key0.types])
  g1, g2 = geom.T
  infos = [GeomInfo(d.geom_xpos[g1], d.geom_xmat[g1], m.geom_size[g1]),
           GeomInfo(d.geom_xpos[g2], d.geom_xmat[g2], m.geom_size[g2])]
  in_axes = [0, 0]
  for i in (0, 1):
    t = int(key0.types[i])
    if t == int(GeomType.BOX):
      infos[i] = _mesh.box(infos[i])
      in_axes[i] = jax.tree_util.tree_map(lambda x: None, infos[i]).replace(
          pos=0, mat=0, size=0, face=0, vert=0)
    elif t == int(GeomType.MESH):
      ids, uniq = data_ids[i], meshes[i]
      # the hulls may be traced (models are jit / vmap arguments): stack with jnp
      table = {f: jp.stack([jp.asarray(getattr(hulls(m)[u], f)) for u in uniq]) for f in _CONVEX_FIELDS}
      if isinstance(ids, np.ndarray):
        sel = np.searchsorted(np.asarray(uniq), ids)
      else:
        sel = jp.searchsorted(jp.asarray(uniq), ids)
      infos[i] = ConvexInfo(**vars(infos[i]), **{f: v[sel] for f, v in table.items()})
      in_axes[i] = 0
  dist, pos, frame = jax.vmap(fn, in_axes=in_axes)(*infos)
  if ncon > 1:
    dist, pos, frame = (jp.concatenate(x) for x in (dist, pos, frame))
  return dist, pos, frame, ncon


def _repeat(contact, ncon: int):
  if ncon == 1:
    return contact
  return jax.tree_util.tree_map(lambda x, r=ncon: jp.repeat(x, r, axis=0), contact)


def collision(m, d):
  """MJX's ``collision_driver.collision`` with mesh groups merged (see the module docstring)."""
  if _mjx_driver_only(m):
    return _ORIGINAL(m, d)
  if d._impl.ncon == 0:
    return d
  groups = _driver._contact_groups(m, d)
  filled: dict = {}  # first key of a class (or each key) -> its contacts
  for keys in _classes(m, list(groups)):
    pairs = int(groups[keys[0]].geom.shape[0])
    if len(keys) == 1 and _cap(m, keys, pairs) == pairs:
      key = keys[0]  # nothing to merge or cut: MJX's own call
      contact = groups[key]
      func = _driver._COLLISION_FUNC[key.types]
      dist, pos, frame = func(m, d, key, contact.geom)
      filled[key] = _repeat(contact, func.ncon).replace(dist=dist, pos=pos, frame=frame)
      continue
    members = [groups[k] for k in keys]
    counts = [int(c.geom.shape[0]) for c in members]
    contact = _concat(members)
    data_ids = [np.concatenate([np.full(n, int(k.data_ids[i])) for k, n in zip(keys, counts)]) for i in (0, 1)]
    meshes = [sorted(set(ids.tolist())) for ids in data_ids]
    total = sum(counts)
    n = _cap(m, keys, total)
    if n < total:  # broad phase: the n pairs whose bounding spheres are nearest
      _, idx = jax.lax.top_k(-_gaps(m, d, keys, contact.geom), k=n)
      contact = _take(contact, idx)
      data_ids = [jp.asarray(ids)[idx] for ids in data_ids]
    dist, pos, frame, ncon = _run(m, d, keys, contact.geom, data_ids, meshes)
    contact = _repeat(contact, ncon).replace(dist=dist, pos=pos, frame=frame)
    if n < total:
      filled[keys[0]] = contact  # a capped class's contacts sit where its first key's would
      continue
    start = 0
    for key, c in zip(keys, counts):  # split back per key, so MJX's order is kept exactly
      filled[key] = _take(contact, slice(start, start + c * ncon))
      start += c * ncon
  by_condim: dict = {}
  for key in groups:  # MJX's order: groups in insertion order, collected by condim
    if key in filled:
      by_condim.setdefault(key.condim, []).append(filled[key])
  contact = _concat(sum([by_condim[k] for k in sorted(by_condim)], []))
  return d.tree_replace({"_impl.contact": contact})


_ORIGINAL = _driver.collision
_ORIGINAL_CONDIM = _driver.make_condim


@contextlib.contextmanager
def merged_collisions() -> Iterator[None]:
  """Within the block, MJX steps (as traced) collide through ``collision``; outside, MJX's own."""
  saved = _driver.collision, _driver.make_condim
  _driver.collision, _driver.make_condim = collision, make_condim
  try:
    yield
  finally:
    _driver.collision, _driver.make_condim = saved


if _forward.collision_driver is not _driver:  # fwd_position must look the function up there
  raise ImportError("mujoco.mjx's forward no longer calls collision_driver.collision; "
                    "dggn_jax.sim.collide needs updating for this mujoco-mjx version")
