"""Execute grasps of many scenes in the labelling trial: what a planner's ``execute_fn`` calls.

``SceneExecutor`` holds one trial model per scene (built and settled once, with the settings the
scene's labels were made with) and runs a batch of (scene, action) rows, grouped by scene, on the
chosen backend: ``mjx`` (``BatchLabeller``, batched on the accelerator, one fixed batch shape so
the compiled program is reused step after step) or ``mujoco`` (the same trial in C MuJoCo,
in-process for small groups, a process pool for large ones).
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from dggn_jax.sim.gripper import GripperSpec
from dggn_jax.sim.model import TrialModel, build_trial_model
from dggn_jax.sim.reference import reference_trials, run_reference
from dggn_jax.sim.settings import TrialSettings

_POOL_MIN_ROWS = 64  # below this a process pool costs more than it saves


class SceneExecutor:
  """Outcomes of grasps in several scenes. scenes: (scene_id, asset, pose) triples."""

  def __init__(self, scenes: Sequence[tuple], settings: TrialSettings, *, backend: str = "mujoco",
               gripper: GripperSpec = GripperSpec(), batch_size: int = 256, processes: int = 0):
    if backend not in ("mjx", "mujoco"):
      raise ValueError(f"backend must be 'mjx' or 'mujoco', got {backend!r}")
    if not scenes:
      raise ValueError("SceneExecutor needs at least one scene")
    self.backend, self.batch_size, self.processes = backend, int(batch_size), int(processes)
    self.models: list[TrialModel] = [build_trial_model(asset, pose, gripper, settings)
                                     for _, asset, pose in scenes]
    self.scene_ids = [str(s[0]) for s in scenes]
    self._labellers: dict[int, object] = {}

  def _mjx(self, i: int):
    if i not in self._labellers:
      from dggn_jax.sim.label import BatchLabeller
      from dggn_jax.sim.trial import make_mjx_trial
      self._labellers[i] = BatchLabeller(make_mjx_trial(self.models[i]), self.batch_size)
    return self._labellers[i]

  def run_scene(self, i: int, actions: np.ndarray) -> dict[str, np.ndarray]:
    actions = np.asarray(actions, np.float64)
    if self.backend == "mjx":
      return self._mjx(i)(actions.astype(np.float32))
    if len(actions) < _POOL_MIN_ROWS or self.processes == 1:
      return reference_trials(self.models[i], actions)
    return run_reference(self.models[i], actions, processes=self.processes or None)

  def __call__(self, scene_index: np.ndarray, actions: np.ndarray) -> np.ndarray:
    """(N,) bool successes of actions (N, 6), row n in scene ``scene_index[n]``."""
    scene_index = np.asarray(scene_index)
    actions = np.asarray(actions)
    if actions.ndim != 2 or actions.shape[1] != 6 or scene_index.shape != (len(actions),):
      raise ValueError(f"need actions (N, 6) and scene_index (N,), got {actions.shape}, {scene_index.shape}")
    if np.any((scene_index < 0) | (scene_index >= len(self.models))):
      raise ValueError(f"scene_index out of range [0, {len(self.models)})")
    out = np.zeros(len(actions), bool)
    for i in np.unique(scene_index):
      rows = np.flatnonzero(scene_index == i)
      out[rows] = np.asarray(self.run_scene(int(i), actions[rows])["success"], bool)
    return out
