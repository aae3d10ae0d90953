"""Execute grasps of many scenes in the labelling trial: what a planner's ``execute_fn`` calls.

``SceneExecutor`` holds one trial model per scene (built and settled once, with the settings the
scene's labels were made with) and runs a batch of (scene, action) rows, grouped by scene, on the
chosen backend: ``mjx`` (``MultiSceneLabeller``: the rows of all scenes of one collision
structure in full batches of one fixed shape, so one compiled program serves every planning step
of every scene of that structure), ``warp`` (``dggn_jax.sim.warp.WarpGroupLabeller``: scenes in
groups of up to ``GROUP_OBJECTS`` objects on one model, as ``dggn label`` runs them) or ``mujoco`` (the same trial in C MuJoCo: in-process for small calls, else on one
``ReferencePool`` of worker processes that holds every scene's model and lives as long as the
executor, so a planner's step after step pays the workers' start-up once; ``close()`` ends it).
"""

from __future__ import annotations

import threading
from typing import Sequence

import numpy as np

from dggn_jax.sim.gripper import GripperSpec
from dggn_jax.sim.model import TrialModel, build_trial_model
from dggn_jax.sim.reference import ReferencePool, reference_trials
from dggn_jax.sim.settings import BACKENDS, TrialSettings

_POOL_MIN_ROWS = 64  # below this a process pool costs more than it saves


class SceneExecutor:
  """Outcomes of grasps in several scenes. scenes: (scene_id, asset, pose) triples."""

  def __init__(self, scenes: Sequence[tuple], settings: TrialSettings, *, backend: str = "mujoco",
               gripper: GripperSpec = GripperSpec(), batch_size: int = 256, processes: int = 0,
               row_size: int | None = None):
    """``batch_size``: grasps per MJX call; ``row_size``: grasps per row of one scene (default
    128 when it divides the batch, else the batch; see ``MultiSceneLabeller``)."""
    if backend not in BACKENDS:
      raise ValueError(f"backend must be one of {BACKENDS}, got {backend!r}")
    if not scenes:
      raise ValueError("SceneExecutor needs at least one scene")
    self.backend, self.batch_size, self.processes = backend, int(batch_size), int(processes)
    self.row_size = row_size
    self.models: list[TrialModel] = [build_trial_model(asset, pose, gripper, settings)
                                     for _, asset, pose in scenes]
    self.scene_ids = [str(s[0]) for s in scenes]
    self.assets = [s[1] for s in scenes]
    self._trials: list | None = None
    self._labeller = None
    self._warp_groups: list | None = None  # backend "warp": scene indices per group
    self._warp_slot: dict = {}  # scene index -> (its group, its index there)
    self._warp: dict = {}  # group index -> its WarpGroupLabeller
    self._pool: ReferencePool | None = None
    self._starter: threading.Thread | None = None

  def start(self) -> None:
    """Start the C MuJoCo worker processes in the background, so that their start-up (seconds:
    every worker imports MuJoCo and unpickles every scene's model) overlaps the caller's work, e.g.
    compiling the network that scores a planner's first candidates. No-op for the other backends
    or with ``processes=1``."""
    if self.backend == "mujoco" and self.processes != 1 and self._pool is None and self._starter is None:
      self._starter = threading.Thread(target=self._reference_pool, name="dggn-pool-start", daemon=True)
      self._starter.start()

  def _reference_pool(self) -> ReferencePool:
    starter = self._starter
    if starter is not None and starter is not threading.current_thread():
      starter.join()  # the pool it started (or nothing, if it failed: then start one here)
      self._starter = None
    if self._pool is None:
      self._pool = ReferencePool(self.models, self.processes or None)
    return self._pool

  @property
  def pool_startup_s(self) -> float | None:
    """Seconds the worker pool took to start (None before it has)."""
    return None if self._pool is None else round(self._pool.startup_s, 2)

  def _pooled(self, n: int) -> bool:
    """C MuJoCo: whether ``n`` grasps go to the worker pool rather than run in-process."""
    return self.processes != 1 and n >= _POOL_MIN_ROWS

  def close(self) -> None:
    """End the C MuJoCo worker processes, if any were started."""
    if self._starter is not None:
      self._starter.join()
      self._starter = None
    if self._pool is not None:
      self._pool.close()
      self._pool = None

  def __enter__(self) -> "SceneExecutor":
    return self

  def __exit__(self, *exc) -> None:
    self.close()

  def _mjx(self):
    if self._labeller is None:
      import jax
      from dggn_jax.sim.label import _row_size
      from dggn_jax.sim.multi import MultiSceneLabeller
      from dggn_jax.sim.trial import make_mjx_trial
      self._trials = [make_mjx_trial(m) for m in self.models]
      ndev = len(jax.devices())
      row = self.row_size or _row_size(self.batch_size, ndev)
      row = -(-int(row) // ndev) * ndev
      self._labeller = MultiSceneLabeller(row, max(1, self.batch_size // row))
    return self._labeller

  def _warp_group(self, i: int) -> tuple:
    """(WarpGroupLabeller of scene ``i``'s group, its index there). The groups (consecutive
    scenes, up to ``warp.GROUP_OBJECTS`` distinct objects each) are cut at the first call; a
    group's labeller (its model and contact pool on the device) is built when first needed."""
    from dggn_jax.sim.warp import WarpGroupLabeller, group_scenes
    if self._warp_groups is None:
      self._warp_groups = group_scenes(self.assets)
      self._warp_slot = {j: (g, k) for g, group in enumerate(self._warp_groups) for k, j in enumerate(group)}
    g, k = self._warp_slot[i]
    if g not in self._warp:
      group = self._warp_groups[g]
      self._warp[g] = WarpGroupLabeller([self.models[j] for j in group], [self.assets[j] for j in group],
                                        self.batch_size)
    return self._warp[g], k

  def run_scene(self, i: int, actions: np.ndarray) -> dict[str, np.ndarray]:
    actions = np.asarray(actions, np.float64)
    if self.backend == "mjx":
      labeller = self._mjx()
      return labeller([self._trials[i]], [actions.astype(np.float32)])[0]
    if self.backend == "warp":
      labeller, k = self._warp_group(i)
      return labeller([k], [actions.astype(np.float32)])[0]
    if self._pooled(len(actions)):
      return self._reference_pool()(actions, i)
    return reference_trials(self.models[i], actions)

  def __call__(self, scene_index: np.ndarray, actions: np.ndarray) -> np.ndarray:
    """(N,) bool successes of actions (N, 6), row n in scene ``scene_index[n]``."""
    scene_index = np.asarray(scene_index)
    actions = np.asarray(actions)
    if actions.ndim != 2 or actions.shape[1] != 6 or scene_index.shape != (len(actions),):
      raise ValueError(f"need actions (N, 6) and scene_index (N,), got {actions.shape}, {scene_index.shape}")
    if np.any((scene_index < 0) | (scene_index >= len(self.models))):
      raise ValueError(f"scene_index out of range [0, {len(self.models)})")
    out = np.zeros(len(actions), bool)
    if self.backend == "mjx":  # every scene in one labeller call: full batches across scenes
      labeller = self._mjx()
      scenes = [int(i) for i in np.unique(scene_index)]
      rows = [np.flatnonzero(scene_index == i) for i in scenes]
      res = labeller([self._trials[i] for i in scenes], [actions[r].astype(np.float32) for r in rows])
      for r, res_i in zip(rows, res):
        out[r] = np.asarray(res_i["success"], bool)
      return out
    scenes = [int(i) for i in np.unique(scene_index)]
    rows = [np.flatnonzero(scene_index == i) for i in scenes]
    if self.backend == "warp":  # a group's scenes in one labeller call
      by_group: dict = {}
      for i, r in zip(scenes, rows):
        labeller, k = self._warp_group(i)
        by_group.setdefault(id(labeller), (labeller, []))[1].append((k, r))
      for labeller, mine in by_group.values():
        res = labeller([k for k, _ in mine], [actions[r].astype(np.float32) for _, r in mine])
        for (_, r), res_i in zip(mine, res):
          out[r] = np.asarray(res_i["success"], bool)
      return out
    if self.backend == "mujoco" and self._pooled(len(actions)):
      # every scene's rows on the pool at once (a step of many searches keeps every core busy)
      res = self._reference_pool().run_many([(i, actions[r]) for i, r in zip(scenes, rows)])
    else:
      res = [self.run_scene(i, actions[r]) for i, r in zip(scenes, rows)]
    for r, res_i in zip(rows, res):
      out[r] = np.asarray(res_i["success"], bool)
    return out
