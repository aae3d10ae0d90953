"""Batched MJX trials over many scenes at once: one compiled program per collision structure.

``BatchLabeller`` runs one scene per call, so a scene of 1,000 grasps fills an 8,192-grasp batch
one-eighth, and every object compiles its own program: MJX's collision driver traces one kernel
per (geom type, mesh) pair and its static model fields are part of the jit cache key, so two cups
whose hulls differ by two faces never share a program. On a GPU, compiling the trial costs tens of
seconds; the paper's 202 scenes were 202 compilations.

Here trials of many scenes share one call and one program:

* ``trial.make_mjx_trial`` already blanks the mesh fields that stepping never reads (so the jit
  key holds only what the dynamics use), and rounds hull sizes up so that a scene's pieces of
  similar size collide in one call (``dggn_jax.sim.collide``).
* ``structure_key`` groups scenes whose trial models have the same pytree structure and leaf
  shapes, apart from the sizes of their convex hulls (face, edge and vertex counts per piece).
* ``pad_hulls`` brings a group's hulls to common sizes (``pad_targets``: the largest, rounded up,
  and sticky across the groups of a process) by repeating a hull's last vertex, face
  (with its normal) and edge at the end; face polygons are widened the way MJX does it itself
  (repeating their last corner). Every collision routine takes arg-max / max / min over these
  rows, and a repeated row ties with its original and comes later, so the result is unchanged
  (tested: padded and unpadded models give the same labels).
* ``MultiSceneLabeller`` stacks a group's models, packs every scene's grasps into rows of
  ``row_size`` grasps (one scene per row) and runs ``rows_per_call`` rows per call of
  ``vmap(vmap(trial, (None, 0)), (0, 0))``: the batch fills with grasps of many scenes.
"""

from __future__ import annotations

import dataclasses
import functools
import time
from typing import Sequence

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from dggn_jax.sim.collide import hull_size, hulls, pad_hull, round_up, with_hulls
from dggn_jax.sim.trial import (MjxTrial, TrialResult, TrialState, close_phase, lift_phase, outcome,
                                placement, trial)

RESULT_FIELDS = tuple(f.name for f in dataclasses.fields(TrialResult))
STATE_FIELDS = tuple(f.name for f in dataclasses.fields(TrialState))


def _fields(x) -> dict:
  return {f.name: getattr(x, f.name) for f in dataclasses.fields(x)}


# Per-grasp functions of (trial, inputs dict) -> outputs dict, one per phase (see _staged).
PHASES = {
    "trial": lambda mt, x: _fields(trial(mt, x["action"])),
    "placement": lambda mt, x: dict(zip(("finite", "in_collision"), placement(mt, x["action"]))),
    "close": lambda mt, x: (lambda st, engaged: {**_fields(st), "engaged": engaged})(
        *close_phase(mt, x["action"])),
    "lift": lambda mt, x: dict(zip(("ok", "held", "rise"), lift_phase(
        mt, x["action"], TrialState(**{k: x[k] for k in STATE_FIELDS})))),
}


def _empty_results() -> dict:
  return {k: np.zeros(0, np.float32 if k == "object_rise" else bool) for k in RESULT_FIELDS}


def _staged(run, actions: list[np.ndarray], mt: MjxTrial) -> list[dict]:
  """Per scene, the results of the full trial with decided trials dropped between phases
  (``TrialSettings.early_exit``): ``run(phase, inputs per scene)`` runs one phase of ``PHASES``
  on each scene's inputs. Placement for all; close for the finite poses not in collision; lift
  for the closed grasps whose pads both touch the object and whose states stayed finite. The
  result is ``trial.outcome`` of what the phases found (a phase not run counts as ok, not held,
  no rise); ``mt`` is any trial of the group (they share the outcome's settings)."""
  placed = run("placement", [{"action": a} for a in actions])
  free = [p["finite"] & ~p["in_collision"] for p in placed]
  closed = run("close", [{"action": a[f]} for a, f in zip(actions, free)])
  go = [c["engaged"] & c["ok"] for c in closed]
  lifted = run("lift", [{"action": a[f][g], **{k: c[k][g] for k in STATE_FIELDS}}
                        for a, f, c, g in zip(actions, free, closed, go)])
  out = []
  for a, p, f, c, g, lf in zip(actions, placed, free, closed, go, lifted):
    ok, held, rise = np.ones(len(a), bool), np.zeros(len(a), bool), np.zeros(len(a), np.float32)
    i_free = np.flatnonzero(f)
    ok[i_free] = c["ok"]
    i_lift = i_free[g]
    ok[i_lift], held[i_lift], rise[i_lift] = lf["ok"], lf["held"], lf["rise"]
    res = outcome(mt, p["finite"], p["in_collision"], ok, held, rise)
    out.append({k: np.asarray(v) for k, v in _fields(res).items()})
  return out


def _models(mt: MjxTrial) -> tuple:
  return (mt.model,) if mt.check_model is mt.model else (mt.model, mt.check_model)


def _replace_models(mt: MjxTrial, models: Sequence) -> MjxTrial:
  if len(models) == 1:
    return mt.replace(model=models[0], check_model=models[0])
  return mt.replace(model=models[0], check_model=models[1])


def hull_sizes(mt: MjxTrial) -> tuple:
  """Per model, per mesh: (vertices, faces, face width, edges), or None for a mesh without a hull."""
  return tuple(tuple(None if c is None else hull_size(c) for c in hulls(m)) for m in _models(mt))


def structure_key(mt: MjxTrial):
  """Hashable key: trials with equal keys can be padded to one shape and share one program."""
  stripped = _replace_models(mt, [with_hulls(m, [None] * len(hulls(m))) for m in _models(mt)])
  leaves, treedef = jax.tree.flatten(stripped)
  hulls_present = tuple(tuple(c is None for c in hulls(m)) for m in _models(mt))
  return treedef, tuple(np.shape(x) for x in leaves), tuple(str(np.asarray(x).dtype) for x in leaves), hulls_present


# Hull sizes are rounded up to a multiple of this, and every group of a structure key in a process
# is padded to at least the sizes an earlier group of that key was padded to (``_PADDED``): the
# test scenes' groups (eval_label), the planning executor's and the training scenes' then share
# their compiled programs instead of each compiling its own (a program costs tens of seconds).
_PADDED: dict = {}  # structure key -> hull sizes its groups were last padded to, in this process
_RUN: set = set()  # (structure key, hull sizes, row size, rows per call, devices) run in this process


def pad_targets(trials: Sequence[MjxTrial], floor: tuple | None = None) -> tuple:
  """Per model, per mesh: the (vertices, faces, face width, edges) to pad to: the group's largest,
  counts rounded up to ``collide.PAD_QUANTUM``, and no smaller than ``floor`` (an earlier group's)."""
  sizes = [hull_sizes(t) for t in trials]
  out = []
  for mi, model_sizes in enumerate(sizes[0]):
    row = []
    for hi, first in enumerate(model_sizes):
      if first is None:
        row.append(None)
        continue
      v, f, w, e = np.max([s[mi][hi] for s in sizes], axis=0)
      target = (round_up(v), round_up(f), int(w), round_up(e))
      if floor is not None:
        target = tuple(max(a, b) for a, b in zip(target, floor[mi][hi]))
      row.append(target)
    out.append(tuple(row))
  return tuple(out)


def _grow_padding(key, trials: Sequence[MjxTrial]) -> tuple:
  """The padding of structure ``key`` grown to cover ``trials`` (kept for later groups)."""
  _PADDED[key] = pad_targets(trials, _PADDED.get(key))
  return _PADDED[key]


def pad_hulls(trials: Sequence[MjxTrial], targets: tuple | None = None) -> list[MjxTrial]:
  """The trials (one ``structure_key``) with every hull padded to ``targets`` (default
  ``pad_targets(trials)``)."""
  if len({structure_key(t) for t in trials}) > 1:
    raise ValueError("pad_hulls needs trials of one structure_key")
  targets = pad_targets(trials) if targets is None else targets
  out = []
  for t in trials:
    models = []
    for mi, m in enumerate(_models(t)):
      padded = [None if c is None else pad_hull(c, *targets[mi][hi]) for hi, c in enumerate(hulls(m))]
      models.append(with_hulls(m, padded))
    out.append(_replace_models(t, models))
  return out


def group_by_structure(trials: Sequence[MjxTrial]) -> list[list[int]]:
  """Indices of ``trials`` grouped by ``structure_key``, groups in order of first appearance."""
  groups: dict = {}
  for i, t in enumerate(trials):
    groups.setdefault(structure_key(t), []).append(i)
  return list(groups.values())


@functools.lru_cache(maxsize=None)
def _shardings(devices: tuple):
  mesh = Mesh(np.array(devices), ("data",))
  return NamedSharding(mesh, PartitionSpec()), NamedSharding(mesh, PartitionSpec(None, "data"))


@functools.lru_cache(maxsize=None)
def _rows_fn(devices: tuple, phase: str = "trial"):
  """jit(vmap over rows (model, inputs) of vmap over a row's grasps (inputs)) of a phase."""
  replicated, grasps = _shardings(devices)
  return jax.jit(jax.vmap(jax.vmap(PHASES[phase], in_axes=(None, 0)), in_axes=(0, 0)),
                 in_shardings=(replicated, grasps), out_shardings=grasps)


class MultiSceneLabeller:
  """Labels the grasps of many scenes, many scenes per call.

  ``rows_per_call * row_size`` grasps per call; ``row_size`` must be a multiple of the device count
  (a row's grasps are spread over the devices). A scene of N grasps takes ceil(N / row_size) rows,
  its last row padded with copies of its first grasp (dropped from the results). The results do
  not depend on the packing: every trial is independent. Trials made with
  ``TrialSettings.early_exit`` run phase by phase, each phase's calls holding only the grasps
  still undecided (``_staged``).
  """

  def __init__(self, row_size: int = 128, rows_per_call: int = 64,
               devices: Sequence[jax.Device] | None = None):
    self.devices = tuple(devices or jax.devices())
    if row_size < 1 or rows_per_call < 1:
      raise ValueError(f"row_size and rows_per_call must be >= 1, got {row_size}, {rows_per_call}")
    if row_size % len(self.devices):
      raise ValueError(f"row_size {row_size} must be a multiple of the {len(self.devices)} devices")
    self.row_size, self.rows_per_call = int(row_size), int(rows_per_call)
    self._replicated, self._grasps = _shardings(self.devices)
    self.calls = 0
    self.programs: set = set()  # (structure key, hull sizes) run: one compiled program each
    self.log: list[dict] = []  # per group: scenes, grasps, calls, seconds, first call's seconds

  def reserve(self, trials: Sequence[MjxTrial]) -> None:
    """Grow the padding of the trials' structure key to cover all of them, so that any subset
    labelled later (a chunk of a group) pads to the same sizes and reuses one program."""
    for group in group_by_structure(trials):
      _grow_padding(structure_key(trials[group[0]]), [trials[i] for i in group])

  def __call__(self, trials: Sequence[MjxTrial], actions: Sequence[np.ndarray]) -> list[dict[str, np.ndarray]]:
    """Per scene, the trial results of its actions (N_i, 6) as a dict of (N_i,) arrays."""
    if len(trials) != len(actions):
      raise ValueError(f"{len(trials)} trials but {len(actions)} action arrays")
    acts = []
    for i, a in enumerate(actions):
      a = np.asarray(a, np.float32)
      if a.size == 0:
        a = a.reshape(0, 6)
      if a.ndim != 2 or a.shape[1] != 6:
        raise ValueError(f"actions[{i}] must be (N, 6), got {a.shape}")
      acts.append(a)
    results: list = [None] * len(trials)
    for group in group_by_structure(trials):
      todo = [i for i in group if len(acts[i])]
      for i in group:
        if not len(acts[i]):
          results[i] = _empty_results()
      if todo:
        for i, res in zip(todo, self._group([trials[i] for i in todo], [acts[i] for i in todo])):
          results[i] = res
    return results

  def _group(self, trials: list[MjxTrial], acts: list[np.ndarray]) -> list[dict]:
    t0 = time.perf_counter()
    key = structure_key(trials[0])
    targets = _grow_padding(key, trials)
    shapes = (key, targets, self.row_size, self.rows_per_call, self.devices)
    new_program = shapes not in _RUN  # the jit compiles once per input shapes, process-wide
    _RUN.add(shapes)
    self.programs.add((key, targets))
    padded = pad_hulls(trials, targets)
    stacked = jax.device_put(jax.tree.map(lambda *xs: np.stack([np.asarray(x) for x in xs]), *padded),
                             self._replicated)
    timing = {"calls": 0, "first": None, "t0": t0, "grasps": {}}
    run = functools.partial(self._rows, stacked, timing)
    if trials[0].early_exit:
      per_scene = _staged(run, acts, trials[0])
    else:
      per_scene = run("trial", [{"action": a} for a in acts])
    self.log.append({"scenes": len(acts), "grasps": int(sum(len(a) for a in acts)),
                     "calls": timing["calls"], "simulated": timing["grasps"],
                     "new_program": new_program, "seconds": round(time.perf_counter() - t0, 3),
                     "first_call_s": None if timing["first"] is None else round(timing["first"], 3)})
    return per_scene

  def _rows(self, stacked, timing: dict, phase: str, inputs: list[dict]) -> list[dict]:
    """Run ``PHASES[phase]`` on each scene's inputs (dicts of (N_k, ...) arrays): rows of
    ``row_size`` grasps of one scene (the last padded with copies of its first grasp), calls of
    ``rows_per_call`` rows (the last padded with copies of its first row); per scene, the outputs."""
    g = self.row_size
    rows_scene, rows_inputs = [], []
    for k, x in enumerate(inputs):
      n = len(x["action"])
      for s in range(0, n, g):
        chunk = {name: v[s:s + g] for name, v in x.items()}
        if n - s < g:
          chunk = {name: np.concatenate([v, np.repeat(v[:1], g - len(v), 0)]) for name, v in chunk.items()}
        rows_scene.append(k)
        rows_inputs.append(chunk)
    timing["grasps"][phase] = int(sum(len(x["action"]) for x in inputs))
    fn = _rows_fn(self.devices, phase)
    if not rows_scene:
      shapes = jax.eval_shape(fn, jax.tree.map(lambda v: v[:1], stacked), jax.tree.map(
          lambda v: jax.ShapeDtypeStruct((1, g) + v.shape[1:], v.dtype), inputs[0]))
      return [{k: np.zeros((0,) + v.shape[2:], v.dtype) for k, v in shapes.items()} for _ in inputs]
    rows_scene = np.asarray(rows_scene)
    rows_inputs = {name: np.stack([r[name] for r in rows_inputs]) for name in rows_inputs[0]}
    outs = []
    for r in range(0, len(rows_scene), self.rows_per_call):
      idx = rows_scene[r:r + self.rows_per_call]
      x = {name: v[r:r + self.rows_per_call] for name, v in rows_inputs.items()}
      n = len(idx)
      if n < self.rows_per_call:  # pad with copies of the first row: one batch shape per group
        idx = np.concatenate([idx, np.repeat(idx[:1], self.rows_per_call - n)])
        x = {name: np.concatenate([v, np.repeat(v[:1], self.rows_per_call - n, 0)]) for name, v in x.items()}
      models = jax.tree.map(lambda v: v[idx], stacked)
      res = fn(models, jax.device_put(x, self._grasps))
      self.calls += 1
      timing["calls"] += 1
      outs.append({k: np.asarray(v)[:n] for k, v in res.items()})
      if timing["first"] is None:
        timing["first"] = time.perf_counter() - timing["t0"]
    merged = {k: np.concatenate([o[k] for o in outs]) for k in outs[0]}
    per_scene = []
    for k, x in enumerate(inputs):
      rows = np.flatnonzero(rows_scene == k)
      n = len(x["action"])
      per_scene.append({f: v[rows].reshape((len(rows) * g,) + v.shape[2:])[:n] for f, v in merged.items()})
    return per_scene
