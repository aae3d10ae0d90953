"""Analysis-by-synthesis grasp planning (paper Sec. IV-E), independent of any model or simulator.

The paper starts from a *failed* grasp and repeatedly moves it, guided by the outcome network's
score, until the simulator reports a success (at most 20 steps): each step samples 10 random
directions in the 6-D pose space and moves to the best-scored one. This module has that planner
(``random_directions``) and a proper cross-entropy method (``cem``), plus a driver that runs many
searches at once against a batched simulator (``run_searches``).

Design: a planner looks like an optax transform (DESIGN.md). A constructor returns a ``Planner``
of three pure, unbatched closures over one search, with a NamedTuple state:

* ``init(initial_action (6,)) -> state``
* ``propose(state, key) -> candidates (K, 6)``  the poses to score this step
* ``update(state, candidates (K, 6), scores (K,)) -> (action (6,), state)``  the pose to execute next

Scoring is *not* inside the planner: the caller scores the candidates between ``propose`` and
``update``. That split is what makes batching clean. ``jax.vmap(propose)`` over M searches gives
(M, K, 6) candidates that one batched network call scores (the network sees M*K rows, not M
separate calls of K rows, and may hold per-search context such as each search's observation);
``jax.vmap(update)`` then consumes the (M, K) scores. For a single search, or when a vmappable
``score_fn (K, 6) -> (K,)`` is at hand, ``step(planner, state, key, score_fn)`` does all three.
No planner needs randomness at ``init``; every step's randomness comes from ``propose``'s key.

Actions are (x, y, z, euler_x, euler_y, euler_z): metres and intrinsic x-y-z Euler radians, the
convention of ``dggn_jax.geometry.action_to_transform``. Planners do *not* move in Euler space,
which is non-uniform and degenerate at pitch +-90 deg: a step ``delta (6,) = (dp (3,), w (3,))`` in
the tangent space moves the position by ``dp`` (world frame, metres) and turns the gripper by the
rotation vector ``w`` (radians) about its own axes through the grasp centre,
``R' = R @ exp([w]x)`` (``retract``); ``local`` is its inverse. A rotation step of 5 deg therefore
is a true 5 deg turn whatever the current orientation.
"""

from __future__ import annotations

import functools
import math
from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from dggn_jax import geometry

# Defaults. The paper's data (appendix) perturbs demonstrations with std 5 cm per position axis and
# 20 deg per Euler angle, so a failed seed typically lies a few cm and ~20 deg from a good grasp.
# random_directions: 1 cm / 5 deg steps cross that distance in ~5-10 steps of the paper's 20, and a
# step is half the pad width (2 cm pads, 5 cm fingers, 8 cm opening: dggn_jax.sim.gripper), so one
# step rarely jumps over a success region.
STEP_POS = 0.01  # m
STEP_ROT = math.radians(5.0)  # rad
# cem: an initial population about half the data's perturbation, so the first population already
# covers where successes of a typical seed lie; min_std (2 mm, 1 deg) keeps it from collapsing
# before the simulator agrees.
CEM_INIT_STD = (0.025, math.radians(10.0))  # (m, rad)
CEM_MIN_STD = (0.002, math.radians(1.0))  # (m, rad)


# --------------------------------------------------------------------------------------------------
# Tangent-space moves on poses
# --------------------------------------------------------------------------------------------------


def _rotvec_to_quat(w: jax.Array) -> jax.Array:
  """Unit quaternion (4,) of a rotation vector w (3,) (axis * angle, radians); exact at w = 0."""
  theta = jnp.linalg.norm(w)
  # sin(theta / 2) / theta = 0.5 * sinc(theta / (2 pi)) with numpy's normalised sinc; 0.5 at 0.
  return jnp.concatenate([jnp.cos(0.5 * theta)[None], w * 0.5 * jnp.sinc(theta / (2.0 * jnp.pi))])


def _quat_to_rotvec(q: jax.Array) -> jax.Array:
  """Rotation vector (3,) with angle in [0, pi] of a unit quaternion (4,)."""
  q = jnp.where(q[0] < 0, -q, q)
  v = q[1:]
  s = jnp.linalg.norm(v)
  angle = 2.0 * jnp.arctan2(s, q[0])
  small = s < 1e-12
  factor = jnp.where(small, 2.0 / jnp.maximum(q[0], 1e-12), angle / jnp.where(small, 1.0, s))
  return v * factor


def retract(action: jax.Array, delta: jax.Array) -> jax.Array:
  """Action (6,) reached from ``action`` (6,) by a tangent step ``delta`` (6,).

  ``delta = (dp, w)``: position += dp (metres, world frame); orientation R -> R @ exp([w]x), a turn
  by |w| radians about the gripper-frame axis w / |w| through the grasp centre.
  """
  geometry._check_shape("action", action, (6,))
  geometry._check_shape("delta", delta, (6,))
  q = geometry.quat_mul(geometry.euler_to_quat(action[3:]), _rotvec_to_quat(delta[3:]))
  euler = geometry.mat_to_euler(geometry.quat_to_mat(geometry.quat_normalize(q)))
  return jnp.concatenate([action[:3] + delta[:3], euler])


def local(action_ref: jax.Array, action: jax.Array) -> jax.Array:
  """Tangent step (6,) from ``action_ref`` (6,) to ``action`` (6,); ``retract``'s inverse.

  ``retract(a, local(a, b)) == b`` as poses, and ``local(a, retract(a, d)) == d`` for |d_rot| < pi.
  The rotation part's norm is the geodesic angle between the two orientations.
  """
  geometry._check_shape("action_ref", action_ref, (6,))
  geometry._check_shape("action", action, (6,))
  q_ref = geometry.euler_to_quat(action_ref[3:])
  q = geometry.euler_to_quat(action[3:])
  w = _quat_to_rotvec(geometry.quat_normalize(geometry.quat_mul(geometry.quat_conj(q_ref), q)))
  return jnp.concatenate([action[:3] - action_ref[:3], w])


def _as_action(x, name: str = "initial_action") -> jax.Array:
  geometry._check_shape(name, x, (6,))
  geometry._check_finite(name, x)
  return jnp.asarray(x, dtype=jnp.result_type(float))


def _nan_to_neg_inf(scores: jax.Array) -> jax.Array:
  """A NaN score (a broken network output) never wins a comparison."""
  return jnp.where(jnp.isnan(scores), -jnp.inf, scores)


def _pos_rot_vector(name: str, value, positive: bool) -> np.ndarray:
  """(6,) per-axis vector from a (pos, rot) pair or a (6,) sequence, validated."""
  arr = np.asarray(value, dtype=np.float64)
  if arr.shape == (2,):
    arr = np.repeat(arr, 3)
  if arr.shape != (6,):
    raise ValueError(f"{name} must be a (pos, rot) pair or 6 values, got shape {np.shape(value)}.")
  if not np.all(np.isfinite(arr)) or np.any(arr < 0) or (positive and np.any(arr == 0)):
    need = "positive" if positive else "non-negative"
    raise ValueError(f"{name} must be finite and {need}, got {value!r}.")
  return arr


def _positive_int(name: str, value) -> int:
  if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
    raise ValueError(f"{name} must be an integer >= 1, got {value!r}.")
  return int(value)


def _positive_float(name: str, value) -> float:
  value = float(value)
  if not (math.isfinite(value) and value > 0):
    raise ValueError(f"{name} must be finite and positive, got {value!r}.")
  return value


# --------------------------------------------------------------------------------------------------
# Planners
# --------------------------------------------------------------------------------------------------


class Planner(NamedTuple):
  """A grasp planner as pure, unbatched closures over one search (see the module docstring).

  init(initial_action (6,)) -> state
  propose(state, key) -> candidates (num_candidates, 6)
  update(state, candidates (num_candidates, 6), scores (num_candidates,)) -> (action (6,), state)
  """
  init: Callable[[jax.Array], Any]
  propose: Callable[[Any, jax.Array], jax.Array]
  update: Callable[[Any, jax.Array, jax.Array], tuple[jax.Array, Any]]
  num_candidates: int


def step(planner: Planner, state, key: jax.Array, score_fn: Callable[[jax.Array], jax.Array]):
  """One planning step of one search: propose, score, update.

  score_fn: candidates (K, 6) -> scores (K,) (success logits; higher is better). Pure and
  vmappable if ``step`` is to be vmapped. Returns (action (6,) to execute, next state).
  """
  candidates = planner.propose(state, key)
  return planner.update(state, candidates, score_fn(candidates))


class RandomDirectionsState(NamedTuple):
  action: jax.Array  # (6,) current pose (x, y, z, euler xyz)
  score: jax.Array  # () its score at the last update; -inf before the first
  count: jax.Array  # () int32, updates so far


def random_directions(num_directions: int = 10, step_pos: float = STEP_POS,
                      step_rot: float = STEP_ROT) -> Planner:
  """The paper's search (Sec. IV-E): move to the best of ``num_directions`` random one-step moves.

  Each step, ``propose`` returns ``num_directions + 1`` candidates: row 0 is the current pose,
  rows 1.. are ``retract(current, d * (step_pos,)*3 + (step_rot,)*3)`` for directions ``d`` drawn
  uniformly on the unit sphere of the 6-D tangent space measured in step units, i.e. every
  candidate lies at distance 1 in the metric |dp / step_pos|^2 + |w / step_rot|^2 (a move may
  trade position for rotation). ``update`` moves to the highest-scored row; ties go to the lowest
  index, so the pose stays put unless some direction scores strictly better than the current pose
  (the current pose is rescored every step, so a score_fn that changes between steps is fine).
  NaN scores never win.

  Args:
    num_directions: random directions per step (paper: 10).
    step_pos: position step, metres (default 1 cm; see STEP_POS).
    step_rot: rotation step, radians (default 5 deg).
  """
  k = _positive_int("num_directions", num_directions)
  # NumPy, not jnp: building a planner (the recipe check does) must not start JAX's backends, or a
  # Warp run could no longer turn JAX's GPU preallocation off (sim.warp.leave_gpu_memory_to_warp)
  scale = np.asarray([_positive_float("step_pos", step_pos)] * 3
                     + [_positive_float("step_rot", step_rot)] * 3)

  def init(initial_action):
    action = _as_action(initial_action)
    return RandomDirectionsState(action=action, score=jnp.array(-jnp.inf, action.dtype),
                                 count=jnp.zeros((), jnp.int32))

  def propose(state, key):
    geometry._check_shape("state.action", state.action, (6,))
    u = jax.random.normal(key, (k, 6), state.action.dtype)
    d = u / jnp.linalg.norm(u, axis=1, keepdims=True)
    moved = jax.vmap(retract, (None, 0))(state.action, d * scale.astype(u.dtype))
    return jnp.concatenate([state.action[None], moved])

  def update(state, candidates, scores):
    geometry._check_shape("candidates", candidates, (k + 1, 6))
    geometry._check_shape("scores", scores, (k + 1,))
    scores = _nan_to_neg_inf(jnp.asarray(scores, state.action.dtype))
    best = jnp.argmax(scores)  # first maximum: row 0 (stay) on ties
    action = candidates[best]
    return action, RandomDirectionsState(action=action, score=scores[best], count=state.count + 1)

  return Planner(init=init, propose=propose, update=update, num_candidates=k + 1)


class CEMState(NamedTuple):
  mean: jax.Array  # (6,) mean pose of the sampling distribution (x, y, z, euler xyz)
  std: jax.Array  # (6,) per-axis std of the tangent-space Gaussian (m, m, m, rad, rad, rad)
  best_action: jax.Array  # (6,) highest-scored candidate of the last population
  best_score: jax.Array  # () its score; -inf before the first update
  count: jax.Array  # () int32, updates so far


def cem(population: int = 64, elites: int = 8, init_std=CEM_INIT_STD, min_std=CEM_MIN_STD,
        momentum: float = 0.1, execute: str = "mean") -> Planner:
  """Cross-entropy method over grasp poses.

  ``propose`` draws ``population`` poses ``retract(mean, eps)``, eps ~ N(0, diag(std^2)) in the
  tangent space at the mean. ``update`` takes the ``elites`` highest-scored candidates, expresses
  them as tangent steps ``local(mean, elite)`` (so it accepts any candidates, not only its own
  samples) and refits: ``mean <- retract(mean, (1 - momentum) * mean(steps))``,
  ``std <- max(momentum * std + (1 - momentum) * std(steps), min_std)``. The tangent-space
  average is one Gauss-Newton step of the Karcher mean, exact to first order in the spread.

  The pose to execute is the refitted mean (``execute="mean"``, the default: an average of the
  elites, robust to a network that over-scores a single sample) or the population's best-scored
  candidate (``execute="best"``).

  Args:
    population: candidates per step (>= elites).
    elites: candidates the distribution is refitted to (>= 1).
    init_std, min_std: (pos m, rot rad) pairs or 6 per-axis values; see CEM_INIT_STD / CEM_MIN_STD.
    momentum: weight of the old mean/std in each refit, in [0, 1).
    execute: "mean" or "best".
  """
  population = _positive_int("population", population)
  elites = _positive_int("elites", elites)
  if elites > population:
    raise ValueError(f"elites ({elites}) must be <= population ({population}).")
  std0 = _pos_rot_vector("init_std", init_std, positive=True)
  std_min = _pos_rot_vector("min_std", min_std, positive=False)
  if np.any(std_min > std0):
    raise ValueError(f"min_std {min_std!r} must not exceed init_std {init_std!r}.")
  momentum = float(momentum)
  if not 0.0 <= momentum < 1.0:
    raise ValueError(f"momentum must be in [0, 1), got {momentum!r}.")
  if execute not in ("mean", "best"):
    raise ValueError(f"execute must be 'mean' or 'best', got {execute!r}.")

  def init(initial_action):
    action = _as_action(initial_action)
    return CEMState(mean=action, std=jnp.asarray(std0, action.dtype), best_action=action,
                    best_score=jnp.array(-jnp.inf, action.dtype), count=jnp.zeros((), jnp.int32))

  def propose(state, key):
    geometry._check_shape("state.mean", state.mean, (6,))
    eps = jax.random.normal(key, (population, 6), state.mean.dtype) * state.std
    return jax.vmap(retract, (None, 0))(state.mean, eps)

  def update(state, candidates, scores):
    geometry._check_shape("candidates", candidates, (population, 6))
    geometry._check_shape("scores", scores, (population,))
    scores = _nan_to_neg_inf(jnp.asarray(scores, state.mean.dtype))
    top_scores, top = jax.lax.top_k(scores, elites)
    steps = jax.vmap(local, (None, 0))(state.mean, candidates[top])  # (elites, 6)
    mean = retract(state.mean, (1.0 - momentum) * jnp.mean(steps, axis=0))
    std = momentum * state.std + (1.0 - momentum) * jnp.std(steps, axis=0)
    std = jnp.maximum(std, jnp.asarray(std_min, std.dtype))
    best_action = candidates[top[0]]
    new = CEMState(mean=mean, std=std, best_action=best_action, best_score=top_scores[0],
                   count=state.count + 1)
    return (mean if execute == "mean" else best_action), new

  return Planner(init=init, propose=propose, update=update, num_candidates=population)


# --------------------------------------------------------------------------------------------------
# Batched driver
# --------------------------------------------------------------------------------------------------


class PlanResult(NamedTuple):
  """Outcome of M searches of up to max_steps executed poses each (NumPy arrays)."""
  success: np.ndarray  # (M,) bool, some executed pose of the search succeeded
  first_success_step: np.ndarray  # (M,) int, index t of the first success in actions; -1 if none
  actions: np.ndarray  # (max_steps, M, 6) executed poses; NaN for steps t >= num_steps
  outcomes: np.ndarray  # (max_steps, M) bool simulator outcomes; False for steps t >= num_steps
  num_steps: int  # steps executed (< max_steps only if every search succeeded early)
  final_state: Any  # the planner state batched over M searches after the last step


@functools.lru_cache(maxsize=32)
def _batched(planner: Planner):
  """Jitted vmaps of a planner's closures, one compile per planner and shape."""
  init = jax.jit(jax.vmap(planner.init))

  @jax.jit
  def propose(state, search_keys, t):
    step_keys = jax.vmap(jax.random.fold_in, (0, None))(search_keys, t)
    return jax.vmap(planner.propose)(state, step_keys)

  @jax.jit
  def update(state, candidates, scores, frozen):
    action, new = jax.vmap(planner.update)(state, candidates, scores)
    keep = lambda old, nxt: jnp.where(frozen.reshape((-1,) + (1,) * (nxt.ndim - 1)), old, nxt)
    return action, jax.tree_util.tree_map(keep, state, new)

  return init, propose, update


def run_searches(planner: Planner, initial_actions, key: jax.Array,
                 score_fn: Callable[[jax.Array], Any], execute_fn: Callable[[np.ndarray], Any],
                 max_steps: int = 20, stop_when_all_succeed: bool = True) -> PlanResult:
  """Run M grasp searches at once until each succeeds or ``max_steps`` poses were executed.

  Each step: one jitted, vmapped ``propose`` gives candidates (M, K, 6); ``score_fn`` is called
  ONCE on all of them, flattened search-major to (M * K, 6) (row ``m * K + k`` is candidate k of
  search m, so a score_fn with per-search context, e.g. each search's observation, can reshape to
  (M, K, 6)) and must return (M * K,) scores; one jitted, vmapped ``update`` gives the M poses to
  execute; ``execute_fn`` is called ONCE on them, a NumPy (M, 6) float array, and returns (M,)
  successes. A search succeeds if any of its executed poses does (paper: success within 20 steps).
  After its first success a search is frozen: its state stops changing and its successful pose is
  executed again (the simulator batch keeps M rows), so its trajectory ends where it succeeded.

  The initial actions are *not* executed: as in the paper they are seeds known to fail.

  Args:
    planner: from ``random_directions`` or ``cem``.
    initial_actions: (M, 6) seed poses, M >= 1.
    key: PRNG key. Search m draws from ``fold_in(fold_in(key, m), t)`` at step t, so its
      randomness does not depend on how many searches run beside it.
    score_fn: (M * K, 6) -> (M * K,) success logits, higher is better. Called on the host between
      jitted planner calls, so pass a jitted function (parameters as arguments, not constants).
    execute_fn: (M, 6) NumPy poses -> (M,) bool successes; a host function (the batched simulator).
    max_steps: most poses executed per search (paper: 20), >= 1.
    stop_when_all_succeed: stop calling execute_fn once every search has succeeded.

  Returns:
    PlanResult (see its fields).
  """
  max_steps = _positive_int("max_steps", max_steps)
  if np.ndim(initial_actions) != 2 or np.shape(initial_actions)[1] != 6 or len(initial_actions) < 1:
    raise ValueError(f"initial_actions must have shape (M, 6) with M >= 1, got {np.shape(initial_actions)}.")
  if not np.all(np.isfinite(np.asarray(initial_actions))):
    raise ValueError("initial_actions hold non-finite values (NaN or inf).")
  initial_actions = jnp.asarray(initial_actions, dtype=jnp.result_type(float))
  m, k = initial_actions.shape[0], planner.num_candidates
  init_b, propose_b, update_b = _batched(planner)

  search_keys = jax.vmap(jax.random.fold_in, (None, 0))(key, jnp.arange(m))
  state = init_b(initial_actions)
  actions = np.full((max_steps, m, 6), np.nan, np.float32)
  outcomes = np.zeros((max_steps, m), bool)
  first = np.full(m, -1, np.int64)
  num_steps = 0
  for t in range(max_steps):
    candidates = propose_b(state, search_keys, jnp.int32(t))  # (M, K, 6)
    scores = jnp.asarray(score_fn(candidates.reshape(m * k, 6)))
    if scores.shape != (m * k,):
      raise ValueError(f"score_fn must return shape ({m * k},) for {m * k} candidates, got {scores.shape}.")
    frozen = jnp.asarray(first >= 0)
    action, state = update_b(state, candidates, scores.reshape(m, k), frozen)
    action = np.asarray(action)
    # A frozen search re-executes the pose that succeeded.
    action = np.where((first >= 0)[:, None], actions[np.maximum(first, 0), np.arange(m)], action)
    ok = np.asarray(execute_fn(action))
    if ok.shape != (m,):
      raise ValueError(f"execute_fn must return shape ({m},) for {m} poses, got {ok.shape}.")
    ok = ok.astype(bool)
    actions[t], outcomes[t] = action, ok
    first = np.where((first < 0) & ok, t, first)
    num_steps = t + 1
    if stop_when_all_succeed and np.all(first >= 0):
      break
  return PlanResult(success=first >= 0, first_success_step=first, actions=actions, outcomes=outcomes,
                    num_steps=num_steps, final_state=state)
