"""The same grasp trial in C MuJoCo (``mujoco.mj_step``) on the same model: the ground truth the MJX
trial is checked against, and the speed peer of the benchmark (``run_reference`` uses all cores).

Outcome definitions are those of ``dggn_jax.sim.trial`` (read its docstring); this module mirrors
it: place + ``mj_forward``, close, smooth-step lift, hold, check. The phases run as
``mujoco.rollout`` calls (C loops over ``mj_step``, bit-identical to stepping from Python, which
cost as much again in per-step overhead): 1.5-1.7x the grasps/s over six categories on 2 cores
(``benchmarks/bench_c_labeller.py``; ``benchmarks/results/c_labeller*_cpu.json``).
"""

from __future__ import annotations

import multiprocessing as mp
import os
import time
from typing import Sequence

import mujoco
import numpy as np
from mujoco import rollout

from dggn_jax.sim.model import PARK_ACTION, TrialModel, lift_profile

RESULT_FIELDS = ("success", "valid", "in_collision", "held", "object_rise")


def _euler_to_quat(e: np.ndarray) -> np.ndarray:
  """Intrinsic x-y-z Euler (3,) -> quaternion (w, x, y, z) (as dggn_jax.geometry.euler_to_quat)."""
  q = np.array([1.0, 0.0, 0.0, 0.0])
  for axis, angle in enumerate(e):
    r = np.zeros(4)
    r[0] = np.cos(0.5 * angle)
    r[1 + axis] = np.sin(0.5 * angle)
    out = np.empty(4)
    mujoco.mju_mulQuat(out, q, r)
    q = out
  return q


def contacts(data: mujoco.MjData) -> tuple[np.ndarray, np.ndarray]:
  """(distance (n,), geom pair (n, 2)) of the n active contacts in ``data``."""
  con = data.contact[:data.ncon]
  return np.asarray(con.dist), np.asarray(con.geom).reshape(-1, 2)


def _place(tm: TrialModel, model: mujoco.MjModel, data: mujoco.MjData, action: np.ndarray) -> None:
  """Reset ``data`` to the static scene and put the open gripper and its target at ``action``."""
  mujoco.mj_resetData(model, data)
  pos, quat = np.asarray(action[:3], np.float64), _euler_to_quat(np.asarray(action[3:], np.float64))
  ga = tm.gripper_qposadr
  data.qpos[ga:ga + 3], data.qpos[ga + 3:ga + 7] = pos, quat
  data.mocap_pos[0], data.mocap_quat[0] = pos, quat


def initial_collision(tm: TrialModel, action: np.ndarray, data: mujoco.MjData | None = None) -> bool:
  """True if the open gripper placed at ``action`` penetrates the object or table deeper than
  ``collision_depth`` (``mj_forward`` of ``tm.check_model``; ``data`` must belong to it)."""
  m = tm.check_model
  data = mujoco.MjData(m) if data is None else data
  _place(tm, m, data, action)
  mujoco.mj_forward(m, data)
  dist, geom = contacts(data)
  grip = np.isin(geom, tm.gripper_geoms).any(axis=1)
  return bool(np.any(grip & (dist < -tm.settings.collision_depth)))


_STATE = mujoco.mjtState
# What the open-loop controls of a rollout set before each step: the finger targets and the pose
# of the gripper's mocap target. The initial state is the full physics state (time, qpos, qvel, act).
_CONTROL_SPEC = int(_STATE.mjSTATE_CTRL) | int(_STATE.mjSTATE_MOCAP_POS) | int(_STATE.mjSTATE_MOCAP_QUAT)
_FULL = int(_STATE.mjSTATE_FULLPHYSICS)
_ROLLOUT = None  # one single-threaded mujoco.rollout.Rollout per process, made on first use


def _state(m: mujoco.MjModel, data: mujoco.MjData) -> np.ndarray:
  """The full physics state of ``data`` (nstate,)."""
  out = np.empty(mujoco.mj_stateSize(m, _FULL))
  mujoco.mj_getState(m, data, out, _FULL)
  return out


def _rollout(m: mujoco.MjModel, data: mujoco.MjData, controls: np.ndarray,
             warmstart: np.ndarray | None = None) -> np.ndarray:
  """Steps ``data`` through ``controls`` (nstep, ncontrol) in C (``mujoco.rollout``: the same
  ``mj_step`` as a Python loop, bit for bit, without its per-step overhead) and returns the state
  after every step (nstep, nstate). ``data`` is left at the last step, contacts included.
  ``warmstart``: the solver's ``qacc_warmstart`` to start from (a rollout starts from zero)."""
  global _ROLLOUT
  if _ROLLOUT is None:
    _ROLLOUT = rollout.Rollout(nthread=0)
  states, _ = _ROLLOUT.rollout(
      m, data, _state(m, data)[None], controls[None], control_spec=_CONTROL_SPEC,
      initial_warmstart=None if warmstart is None else warmstart[None])
  return states[0]


def _states_ok(m: mujoco.MjModel, settings, states: np.ndarray) -> bool:
  """True if in every row of ``states`` (n, nstate; full physics) qpos and qvel are finite and
  every |qvel| < ``max_speed`` (the definition of ``valid`` in ``dggn_jax.sim.trial``)."""
  q = mujoco.mj_stateSize(m, int(_STATE.mjSTATE_TIME))  # states are laid out time, qpos, qvel, ...
  qpos, qvel = states[:, q:q + m.nq], states[:, q + m.nq:q + m.nq + m.nv]
  return bool(np.isfinite(qpos).all() and np.isfinite(qvel).all()
              and (qvel.size == 0 or np.abs(qvel).max() < settings.max_speed))


def reference_trial(tm: TrialModel, action, data: mujoco.MjData | None = None,
                    check_data: mujoco.MjData | None = None) -> dict:
  """One trial in C MuJoCo; returns the fields of ``TrialResult`` as Python scalars.

  ``data`` (of ``tm.mj_model``) and ``check_data`` (of ``tm.check_model``) may be passed for reuse.
  The close phase and the lift + hold phases are each one ``mujoco.rollout`` call (the early exit
  decides between them); validity is checked on every step's state afterwards, which gives the
  label a step-by-step check would: once a state is invalid the trial is invalid.
  """
  m, s = tm.mj_model, tm.settings
  data = mujoco.MjData(m) if data is None else data
  action = np.asarray(action, np.float64).reshape(6)
  finite = bool(np.all(np.isfinite(action)))
  if not finite:
    action = np.array(PARK_ACTION)
  # MJX runs in float32; round the pose the same way so both start from the same numbers.
  action = action.astype(np.float32).astype(np.float64)
  in_collision = initial_collision(tm, action, check_data)
  cut = {"success": False, "valid": finite, "in_collision": in_collision, "held": False,
         "object_rise": 0.0}  # a trial that early_exit stops (the label is decided)
  if not finite or (s.early_exit and in_collision):
    return cut  # a non-finite pose is invalid whatever its parked stand-in would do
  _place(tm, m, data, action)
  data.ctrl[:] = tm.gripper.finger_travel
  invalid = dict(cut, valid=False)
  if not _states_ok(m, s, _state(m, data)[None]):
    return invalid

  def pads_touch_object():
    dist, geom = contacts(data)
    obj = np.isin(geom, tm.object_geoms)
    touching = dist < 0.0

    def pad_touches(finger):
      pair = ((geom[:, 0] == finger) & obj[:, 1]) | ((geom[:, 1] == finger) & obj[:, 0])
      return bool(np.any(pair & touching))

    return pad_touches(tm.finger_geoms[0]) and pad_touches(tm.finger_geoms[1])

  z0 = float(action[2])
  targets = np.concatenate([np.full(s.close_steps, z0), z0 + lift_profile(s.lift_steps, s.lift_height),
                            np.full(s.hold_steps, z0 + s.lift_height)])
  # one row of controls per step: finger targets, mocap position (z follows the profile), quat
  controls = np.tile(np.concatenate([data.ctrl, data.mocap_pos.ravel(), data.mocap_quat.ravel()]),
                     (len(targets), 1))
  controls[:, m.nu + 2] = targets
  if not _states_ok(m, s, _rollout(m, data, controls[:s.close_steps])):
    return invalid
  if s.early_exit and not pads_touch_object():
    return cut
  if not _states_ok(m, s, _rollout(m, data, controls[s.close_steps:], data.qacc_warmstart.copy())):
    return invalid
  held = pads_touch_object()
  oa = tm.object_qposadr
  rise = float(data.qpos[oa + 2] - m.qpos0[oa + 2])
  success = not in_collision and held and rise >= s.min_object_rise
  return {"success": success, "valid": True, "in_collision": in_collision, "held": held,
          "object_rise": rise}


def reference_trials(tm: TrialModel, actions: np.ndarray) -> dict[str, np.ndarray]:
  """Serial trials of actions (N, 6); returns arrays (N,) per result field."""
  data, check = mujoco.MjData(tm.mj_model), mujoco.MjData(tm.check_model)
  rows = [reference_trial(tm, a, data, check) for a in np.asarray(actions)]
  return {k: np.array([r[k] for r in rows]) for k in RESULT_FIELDS}


_WORKER_TMS: tuple = ()


def _init_worker(tms: tuple) -> None:
  global _WORKER_TMS
  _WORKER_TMS = tms


def _worker(task: tuple) -> dict[str, np.ndarray]:
  model, actions = task
  return reference_trials(_WORKER_TMS[model], actions)


def _ping(_) -> int:
  time.sleep(0.05)  # long enough that one worker cannot answer every ping alone
  return os.getpid()


def _as_actions(actions) -> np.ndarray:
  actions = np.asarray(actions, np.float64)
  if actions.ndim != 2 or actions.shape[1] != 6:
    raise ValueError(f"actions must be (N, 6), got {actions.shape}")
  return actions


class ReferencePool:
  """C MuJoCo trials of one or several trial models on ``processes`` worker processes that stay up
  between calls (a context manager; ``close()`` ends them).

  Starting the workers (spawned interpreters that import MuJoCo and unpickle the models) costs
  about a second each, which is not trial time: ``startup_s`` is measured apart, after every worker
  has answered, so that a timed call measures the trials alone (the speed peer of the benchmarks),
  and a caller that runs many small calls (a planner, step after step) pays it once.
  """

  def __init__(self, tms: TrialModel | Sequence[TrialModel], processes: int | None = None,
               chunk: int = 16):
    self.models = (tms,) if isinstance(tms, TrialModel) else tuple(tms)
    if not self.models:
      raise ValueError("ReferencePool needs at least one trial model")
    self.processes = int(processes or os.cpu_count() or 1)
    if self.processes < 1 or chunk < 1:
      raise ValueError(f"processes and chunk must be >= 1, got {self.processes}, {chunk}")
    self.chunk = int(chunk)
    t0 = time.perf_counter()
    ctx = mp.get_context("spawn")  # no fork of a process that has started JAX's threads
    self._pool = ctx.Pool(self.processes, initializer=_init_worker, initargs=(self.models,))
    pids: set[int] = set()
    for _ in range(20):  # until every worker is up (each ping keeps one worker busy 50 ms)
      pids |= set(self._pool.map(_ping, range(2 * self.processes), chunksize=1))
      if len(pids) >= self.processes:
        break
    self.startup_s = time.perf_counter() - t0

  def __call__(self, actions, model: int = 0) -> dict[str, np.ndarray]:
    """Trials of actions (N, 6) in trial model ``model``, in order; arrays (N,) per result field."""
    return self.run_many([(model, actions)])[0]

  def run_many(self, groups: Sequence[tuple[int, np.ndarray]]) -> list[dict[str, np.ndarray]]:
    """Result dicts of several (model index, actions (N, 6)) groups, all on the pool at once."""
    groups = [(int(m), _as_actions(a)) for m, a in groups]
    for m, _ in groups:
      if not 0 <= m < len(self.models):
        raise ValueError(f"model index {m} out of range [0, {len(self.models)})")
    tasks = [[(m, a[i:i + self.chunk]) for i in range(0, len(a), self.chunk)] for m, a in groups]
    parts = iter(self._pool.map(_worker, [t for ts in tasks for t in ts], chunksize=1))
    out = []
    for ts in tasks:  # each group's chunks come back in order, one after the other
      mine = [next(parts) for _ in ts]
      out.append({k: np.concatenate([p[k] for p in mine]) if mine else np.array([])  # as serial
                  for k in RESULT_FIELDS})
    return out

  def close(self) -> None:
    self._pool.close()
    self._pool.join()

  def __enter__(self) -> "ReferencePool":
    return self

  def __exit__(self, *exc) -> None:
    self._pool.terminate() if exc[0] is not None else self.close()


def run_reference(tm: TrialModel, actions: np.ndarray, processes: int | None = None,
                  chunk: int = 16) -> dict[str, np.ndarray]:
  """Trials of actions (N, 6) on ``processes`` CPU processes (default: all cores), in order (a
  ``ReferencePool`` for this call alone; keep one for repeated calls)."""
  actions = _as_actions(actions)
  processes = processes or os.cpu_count() or 1
  if processes == 1 or len(actions) <= chunk:
    return reference_trials(tm, actions)
  with ReferencePool(tm, min(processes, -(-len(actions) // chunk)), chunk) as pool:
    return pool(actions)
