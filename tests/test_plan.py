"""Grasp planners on a synthetic problem with a known optimum, against NumPy references and loops.

The test problem, its simulator and its seeds are plain NumPy (an independent reference for
plan.retract / plan.local, and no XLA compiles: this suite is compile-bound on a 2-core CPU, so the
planners are compiled for as few shapes as possible, M = 64 searches throughout).
"""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from dggn_jax import plan

ATOL = 1e-5  # float32 round-off on unit-scale quantities

# Synthetic problem: the "simulator" succeeds iff the pose is within TOL_POS / TOL_ROT of TARGET;
# the "network" is a smooth logit peaked 3 mm / 2 deg off the true target (a slightly wrong model).
TARGET = np.array([0.05, -0.02, 0.15, math.pi - 0.2, 0.3, 0.5], np.float32)
MODEL_TARGET = TARGET + np.array([0.003, 0.0, 0.0, 0.0, math.radians(2.0), 0.0], np.float32)
TOL_POS, TOL_ROT = 0.01, math.radians(10.0)
SIGMA_POS, SIGMA_ROT = 0.02, math.radians(10.0)
M, MAX_STEPS = 64, 20
MIN_SUCCESS = 0.9  # planners guided by the smooth score, from seeds 5 cm / 15 deg away
MAX_NOISE_SUCCESS = 0.3  # the same planners guided by noise


# --------------------------------------------------------------------------------------------------
# NumPy references (float64, batched over leading axes)
# --------------------------------------------------------------------------------------------------


def np_euler_to_mat(e):
  """(..., 3) intrinsic x-y-z Euler -> (..., 3, 3), R = Rx(a) Ry(b) Rz(c)."""
  e = np.asarray(e, np.float64)
  c, s = np.cos(e), np.sin(e)
  one, zero = np.ones_like(c[..., 0]), np.zeros_like(c[..., 0])
  rx = np.stack([one, zero, zero, zero, c[..., 0], -s[..., 0], zero, s[..., 0], c[..., 0]], -1)
  ry = np.stack([c[..., 1], zero, s[..., 1], zero, one, zero, -s[..., 1], zero, c[..., 1]], -1)
  rz = np.stack([c[..., 2], -s[..., 2], zero, s[..., 2], c[..., 2], zero, zero, zero, one], -1)
  shape = e.shape[:-1] + (3, 3)
  return rx.reshape(shape) @ ry.reshape(shape) @ rz.reshape(shape)


def np_mat_to_euler(R):
  """(..., 3, 3) -> (..., 3) intrinsic x-y-z Euler."""
  return np.stack([np.arctan2(-R[..., 1, 2], R[..., 2, 2]), np.arcsin(np.clip(R[..., 0, 2], -1, 1)),
                   np.arctan2(-R[..., 0, 1], R[..., 0, 0])], -1)


def np_rotvec_to_mat(w):
  """Rodrigues: (..., 3) rotation vector -> (..., 3, 3)."""
  w = np.asarray(w, np.float64)
  theta = np.linalg.norm(w, axis=-1)[..., None, None]
  k = np.zeros(w.shape[:-1] + (3, 3))
  k[..., 0, 1], k[..., 0, 2], k[..., 1, 2] = -w[..., 2], w[..., 1], -w[..., 0]
  k = k - np.swapaxes(k, -1, -2)
  safe = np.where(theta > 1e-12, theta, 1.0)
  a = np.where(theta > 1e-12, np.sin(safe) / safe, 1.0)
  b = np.where(theta > 1e-12, (1 - np.cos(safe)) / safe ** 2, 0.5)
  return np.eye(3) + a * k + b * (k @ k)


def np_mat_to_rotvec(R):
  """(..., 3, 3) -> (..., 3) rotation vector, angle < pi."""
  angle = np.arccos(np.clip((np.trace(R, axis1=-2, axis2=-1) - 1) / 2, -1, 1))[..., None]
  vee = np.stack([R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0], R[..., 1, 0] - R[..., 0, 1]], -1)
  return vee * np.where(angle > 1e-8, angle / (2 * np.sin(np.maximum(angle, 1e-8))), 0.5)


def np_retract(a, d):
  """Pose (..., 6) moved by tangent step (..., 6): p + dp, R @ exp([w]x)."""
  a, d = np.asarray(a, np.float64), np.asarray(d, np.float64)
  R = np_euler_to_mat(a[..., 3:]) @ np_rotvec_to_mat(d[..., 3:])
  return np.concatenate([a[..., :3] + d[..., :3], np_mat_to_euler(R)], -1)


def np_local(a, b):
  """Tangent step (..., 6) from pose a to pose b."""
  a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
  R = np.swapaxes(np_euler_to_mat(a[..., 3:]), -1, -2) @ np_euler_to_mat(b[..., 3:])
  return np.concatenate([b[..., :3] - a[..., :3], np_mat_to_rotvec(R)], -1)


def np_errors(target, actions):
  """Position error (...,) metres and geodesic angle (...,) radians of actions (..., 6)."""
  d = np_local(target, actions)
  return np.linalg.norm(d[..., :3], axis=-1), np.linalg.norm(d[..., 3:], axis=-1)


def np_score(actions):
  dp, dr = np_errors(MODEL_TARGET, actions)
  return -(dp / SIGMA_POS) ** 2 - (dr / SIGMA_ROT) ** 2


def simulate(actions):
  """(M, 6) NumPy -> (M,) bool: success iff within tolerance of TARGET."""
  dp, dr = np_errors(TARGET, actions)
  return (dp < TOL_POS) & (dr < TOL_ROT)


def failed_seeds(n, seed=0):
  """(n, 6) float32 poses 5 cm and 15 deg from TARGET in random directions (all fail)."""
  rng = np.random.default_rng(seed)
  u, w = rng.normal(size=(n, 3)), rng.normal(size=(n, 3))
  delta = np.concatenate([0.05 * u / np.linalg.norm(u, axis=1, keepdims=True),
                          math.radians(15.0) * w / np.linalg.norm(w, axis=1, keepdims=True)], axis=1)
  seeds = np_retract(TARGET, delta).astype(np.float32)
  assert not simulate(seeds).any()
  return seeds


# --------------------------------------------------------------------------------------------------
# The "networks" (jittable, as the planners need) and the planners under test
# --------------------------------------------------------------------------------------------------


@jax.jit
def smooth_score(actions):
  """(N, 6) -> (N,) logits, max at MODEL_TARGET; jnp twin of np_score through plan.local."""
  d = jax.vmap(plan.local, (None, 0))(jnp.asarray(MODEL_TARGET), actions)
  return (-(jnp.linalg.norm(d[:, :3], axis=1) / SIGMA_POS) ** 2
          - (jnp.linalg.norm(d[:, 3:], axis=1) / SIGMA_ROT) ** 2)


@jax.jit
def noise_score(actions):
  """(N, 6) -> (N,) a deterministic pseudo-random hash of the pose, uncorrelated with success."""
  w = jnp.array([311.7, -173.3, 271.9, 13.1, -29.3, 17.7])
  x = jnp.sin(actions @ w) * 43758.5453
  return x - jnp.floor(x)


def _jit(p):
  """Jitted single-search closures (eager dispatch of every small op is slow on a 2-core CPU)."""
  return p._replace(init=jax.jit(p.init), propose=jax.jit(p.propose), update=jax.jit(p.update))


PLANNERS = {"random_directions": plan.random_directions(), "cem": plan.cem()}
JIT = {name: _jit(p) for name, p in PLANNERS.items()}


# --------------------------------------------------------------------------------------------------
# Tangent-space moves
# --------------------------------------------------------------------------------------------------


def test_retract_and_local_match_numpy_rodrigues():
  rng = np.random.default_rng(0)
  a = np.concatenate([rng.normal(size=(16, 3)) * 0.1, rng.uniform(-1.2, 1.2, (16, 3))], 1)
  d = np.concatenate([rng.normal(size=(16, 3)) * 0.02, rng.normal(size=(16, 3)) * 0.5], 1)
  d[0] = 0.0  # the zero step is the identity
  b = np.asarray(jax.jit(jax.vmap(plan.retract))(jnp.asarray(a, jnp.float32), jnp.asarray(d, jnp.float32)))
  np.testing.assert_allclose(np_local(np_retract(a, d), b), np.zeros((16, 6)), atol=1e-5)
  np.testing.assert_allclose(b[0], a[0], atol=ATOL)
  back = np.asarray(jax.jit(jax.vmap(plan.local))(jnp.asarray(a, jnp.float32), jnp.asarray(b)))
  np.testing.assert_allclose(back, d, atol=1e-5)
  np.testing.assert_allclose(np.asarray(smooth_score(jnp.asarray(b))), np_score(b), rtol=1e-4, atol=1e-4)


# --------------------------------------------------------------------------------------------------
# random_directions
# --------------------------------------------------------------------------------------------------


def test_random_directions_candidates_are_one_step_away():
  p = JIT["random_directions"]
  state = p.init(jnp.asarray(failed_seeds(1)[0]))
  cands = np.asarray(p.propose(state, jax.random.key(1)))
  assert cands.shape == (11, 6) and p.num_candidates == 11
  np.testing.assert_array_equal(cands[0], state.action)
  d = np_local(state.action, cands[1:]) / np.array([plan.STEP_POS] * 3 + [plan.STEP_ROT] * 3)
  np.testing.assert_allclose(np.linalg.norm(d, axis=1), np.ones(10), atol=1e-3)
  assert np.std(d, axis=0).min() > 0.1  # directions actually vary on every axis


def test_random_directions_moves_to_best_and_never_to_a_worse_pose():
  p = JIT["random_directions"]
  state = p.init(jnp.asarray(failed_seeds(1, seed=3)[0]))
  prev, moved = np_score(state.action), 0
  for t in range(30):
    cands = p.propose(state, jax.random.key(t))
    scores = smooth_score(cands)
    action, new = p.update(state, cands, scores)
    np.testing.assert_array_equal(action, cands[int(np.argmax(scores))])
    np.testing.assert_array_equal(new.action, action)
    now = np_score(action)
    assert now >= prev - 1e-4, (t, prev, now)
    assert float(new.score) >= float(scores[0])  # never below the current pose's own score
    moved += int(not np.array_equal(action, state.action))
    state, prev = new, now
  assert moved >= 5 and int(state.count) == 30


def test_random_directions_stays_when_no_direction_is_better():
  p = JIT["random_directions"]
  state = p.init(jnp.asarray(MODEL_TARGET))  # at the score's maximum: every move is worse
  cands = p.propose(state, jax.random.key(0))
  action, _ = p.update(state, cands, smooth_score(cands))
  np.testing.assert_array_equal(action, MODEL_TARGET)
  # Ties go to the current pose; NaN scores never win.
  action, new = p.update(state, cands, jnp.zeros(11).at[5].set(jnp.nan))
  np.testing.assert_array_equal(action, cands[0])
  assert float(new.score) == 0.0


# --------------------------------------------------------------------------------------------------
# cem
# --------------------------------------------------------------------------------------------------


def test_cem_update_refits_to_the_elites():
  p = JIT["cem"]  # population 64, elites 8, momentum 0.1
  state = p.init(jnp.asarray(failed_seeds(1, seed=5)[0]))
  cands = p.propose(state, jax.random.key(2))
  assert cands.shape == (64, 6) and p.num_candidates == 64
  scores = jnp.asarray(np.random.default_rng(0).permutation(64), jnp.float32)
  action, new = p.update(state, cands, scores)
  top = np.argsort(-np.asarray(scores))[:8]
  steps = np_local(state.mean, np.asarray(cands)[top])
  np.testing.assert_allclose(np_local(np_retract(state.mean, 0.9 * steps.mean(0)), new.mean), np.zeros(6),
                             atol=1e-5)
  min_std = np.array([plan.CEM_MIN_STD[0]] * 3 + [plan.CEM_MIN_STD[1]] * 3)
  expected_std = np.maximum(0.1 * np.asarray(state.std) + 0.9 * steps.std(0), min_std)
  np.testing.assert_allclose(new.std, expected_std, atol=1e-5)
  np.testing.assert_array_equal(action, new.mean)
  np.testing.assert_array_equal(new.best_action, cands[top[0]])
  assert float(new.best_score) == 63.0 and int(new.count) == 1
  # Elites that all coincide: the spread falls to momentum * std, floored at min_std.
  same = jnp.broadcast_to(state.mean, cands.shape)
  np.testing.assert_allclose(p.update(state, same, scores)[1].std, np.maximum(0.1 * np.asarray(state.std), min_std),
                             rtol=1e-5)
  # execute="best" proposes the top candidate instead of the mean.
  action, _ = jax.jit(plan.cem(execute="best").update)(state, cands, scores)
  np.testing.assert_array_equal(action, cands[top[0]])


def test_cem_samples_have_the_state_std():
  p = JIT["cem"]
  state = p.init(jnp.asarray(TARGET))
  d = np.concatenate([np_local(state.mean, np.asarray(p.propose(state, jax.random.key(i))))
                      for i in range(64)])  # 4096 samples
  np.testing.assert_allclose(d.std(0), [plan.CEM_INIT_STD[0]] * 3 + [plan.CEM_INIT_STD[1]] * 3, rtol=0.06)
  np.testing.assert_allclose(d.mean(0) / np.asarray(state.std), np.zeros(6), atol=0.06)


# --------------------------------------------------------------------------------------------------
# Purity: vmap == loop, jit == eager
# --------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("name", sorted(PLANNERS))
def test_driver_vmap_of_update_equals_a_loop_of_updates(name):
  """run_searches' jit(vmap(propose / update)) against single-search updates, one search at a time.

  The loop knows nothing of M, so this also shows a search's randomness is independent of M.
  """
  p = JIT[name]
  seeds = failed_seeds(M, seed=11)
  key, steps = jax.random.key(5), 4
  r = plan.run_searches(PLANNERS[name], seeds, key, smooth_score, simulate, max_steps=steps,
                        stop_when_all_succeed=False)
  for m in (0, 1, M - 1):
    state = p.init(jnp.asarray(seeds[m]))
    for t in range(steps):
      c = p.propose(state, jax.random.fold_in(jax.random.fold_in(key, m), t))
      a, state = p.update(state, c, smooth_score(c))
      np.testing.assert_allclose(r.actions[t, m], a, atol=1e-4)
      if r.first_success_step[m] == t:
        break  # frozen from here on
    for leaf, batched in zip(jax.tree_util.tree_leaves(state), jax.tree_util.tree_leaves(r.final_state)):
      np.testing.assert_allclose(leaf, batched[m], atol=1e-4)


def test_vmap_of_step_with_a_per_search_score_fn_equals_a_loop():
  """jax.vmap over searches with the score_fn called inside (it sees (K, 6) per search)."""
  p, pj = PLANNERS["random_directions"], JIT["random_directions"]
  n = 4
  seeds = jnp.asarray(failed_seeds(n, seed=7))
  keys = jax.random.split(jax.random.key(4), n)
  batched_step = jax.jit(jax.vmap(lambda s, k: plan.step(p, s, k, smooth_score)))
  actions, new = batched_step(jax.vmap(p.init)(seeds), keys)
  for i in range(n):
    s = pj.init(seeds[i])
    c = pj.propose(s, keys[i])
    a, nxt = pj.update(s, c, smooth_score(c))
    np.testing.assert_allclose(a, actions[i], atol=ATOL)
    for leaf, batched in zip(jax.tree_util.tree_leaves(nxt), jax.tree_util.tree_leaves(new)):
      np.testing.assert_allclose(leaf, batched[i], atol=ATOL)
  # jit == eager, once (update only: eager dispatch of every small op is slow).
  s = p.init(seeds[0])
  c = pj.propose(s, keys[0])
  a, nxt = p.update(s, c, smooth_score(c))
  np.testing.assert_allclose(a, actions[0], atol=ATOL)
  np.testing.assert_allclose(nxt.score, new.score[0], atol=ATOL)


# --------------------------------------------------------------------------------------------------
# The driver on the synthetic problem
# --------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("name", sorted(PLANNERS))
def test_planner_guided_by_the_score_succeeds_and_noise_does_not(name):
  p = PLANNERS[name]
  seeds = failed_seeds(M, seed=11)
  good = plan.run_searches(p, seeds, jax.random.key(0), smooth_score, simulate, max_steps=MAX_STEPS)
  noise = plan.run_searches(p, seeds, jax.random.key(0), noise_score, simulate, max_steps=MAX_STEPS)
  rate, noise_rate = good.success.mean(), noise.success.mean()
  assert rate >= MIN_SUCCESS, (name, rate)
  assert noise_rate <= MAX_NOISE_SUCCESS and rate - noise_rate >= 0.6, (name, rate, noise_rate)
  # The executed trajectory really is what the simulator judged.
  for r in (good, noise):
    done = r.first_success_step >= 0
    np.testing.assert_array_equal(done, r.success)
    np.testing.assert_array_equal(r.success, r.outcomes[:r.num_steps].any(0))
    for m in np.flatnonzero(done):
      t = r.first_success_step[m]
      assert r.outcomes[t, m] and not r.outcomes[:t, m].any()
    np.testing.assert_array_equal(simulate(r.actions[:r.num_steps]), r.outcomes[:r.num_steps])


@pytest.mark.parametrize("name", sorted(PLANNERS))
def test_skipping_succeeded_searches_changes_no_result_and_simulates_less(name):
  """plan_eval.skip_succeeded: a frozen search's pose is not simulated again; nothing else changes."""
  from dggn_jax import plan_eval
  p = PLANNERS[name]
  seeds = failed_seeds(M, seed=17)
  full = plan.run_searches(p, seeds, jax.random.key(3), smooth_score, simulate, max_steps=MAX_STEPS,
                           stop_when_all_succeed=False)
  asked = []

  def execute(rows, actions):
    asked.append(rows.copy())
    assert actions.shape == (len(rows), 6)
    return simulate(actions)

  run = plan_eval.skip_succeeded(execute, M)
  skip = plan.run_searches(p, seeds, jax.random.key(3), smooth_score, run, max_steps=MAX_STEPS,
                           stop_when_all_succeed=False)
  assert full.success.mean() >= MIN_SUCCESS
  for field in ("success", "first_success_step", "outcomes", "actions"):
    np.testing.assert_array_equal(getattr(skip, field), getattr(full, field))
  # Step t simulates exactly the searches that had not succeeded before it.
  for t, rows in enumerate(asked):
    before = (full.first_success_step >= 0) & (full.first_success_step < t)
    np.testing.assert_array_equal(rows, np.flatnonzero(~before))
  assert run.grasps == sum(len(r) for r in asked) < MAX_STEPS * M


def test_driver_calls_the_simulator_once_per_step_with_all_rows():
  p = PLANNERS["random_directions"]
  calls, score_rows = [], []

  def execute(actions):
    assert isinstance(actions, np.ndarray)
    calls.append(actions.copy())
    return simulate(actions)

  def score(actions):
    score_rows.append(actions.shape)
    return smooth_score(actions)

  r = plan.run_searches(p, failed_seeds(M, seed=13), jax.random.key(1), score, execute, max_steps=7,
                        stop_when_all_succeed=False)
  assert len(calls) == 7 and all(c.shape == (M, 6) for c in calls)
  assert score_rows == [(M * 11, 6)] * 7
  assert r.actions.shape == (7, M, 6) and r.outcomes.shape == (7, M) and r.num_steps == 7
  np.testing.assert_array_equal(np.stack(calls), r.actions)
  assert r.success.shape == (M,) and r.first_success_step.shape == (M,)


def test_driver_freezes_succeeded_searches_and_stops_when_all_succeed():
  p = PLANNERS["random_directions"]
  # Search 0 starts at the score's maximum (its first step already succeeds), the others far away.
  seeds = np.concatenate([MODEL_TARGET[None], failed_seeds(M - 1, seed=17)])
  r = plan.run_searches(p, seeds, jax.random.key(2), smooth_score, simulate, max_steps=20,
                        stop_when_all_succeed=False)
  assert r.first_success_step[0] == 0 and r.num_steps == 20
  np.testing.assert_array_equal(r.actions[:, 0], np.repeat(r.actions[:1, 0], 20, axis=0))
  assert int(r.final_state.count[0]) == 1 and int(r.final_state.count[1]) > 1  # 0 frozen after one
  assert len({tuple(a) for a in r.actions[:, 1]}) > 1  # search 1 kept moving
  # Everyone succeeds at step 0: the loop stops, later steps are padding.
  calls = []
  r = plan.run_searches(p, np.repeat(MODEL_TARGET[None], M, axis=0), jax.random.key(2), smooth_score,
                        lambda a: calls.append(a) or simulate(a), max_steps=20)
  assert r.num_steps == 1 and len(calls) == 1 and r.success.all()
  assert np.isnan(r.actions[1:]).all() and not r.outcomes[1:].any()


# --------------------------------------------------------------------------------------------------
# Bad inputs
# --------------------------------------------------------------------------------------------------


def test_bad_inputs_raise():
  p = PLANNERS["random_directions"]
  with pytest.raises(ValueError, match="initial_action"):
    p.init(jnp.zeros(5))
  with pytest.raises(ValueError, match="jax.vmap"):
    p.init(jnp.zeros((3, 6)))
  state = JIT["random_directions"].init(jnp.zeros(6))
  with pytest.raises(ValueError, match="candidates"):
    p.update(state, jnp.zeros((10, 6)), jnp.zeros(10))
  with pytest.raises(ValueError, match="scores"):
    p.update(state, jnp.zeros((11, 6)), jnp.zeros(10))
  with pytest.raises(ValueError, match="elites"):
    plan.cem(population=4, elites=8)
  with pytest.raises(ValueError, match="population"):
    plan.cem(population=0)
  with pytest.raises(ValueError, match="momentum"):
    plan.cem(momentum=1.0)
  with pytest.raises(ValueError, match="init_std"):
    plan.cem(init_std=(0.0, 0.1))
  with pytest.raises(ValueError, match="min_std"):
    plan.cem(init_std=(0.01, 0.1), min_std=(0.02, 0.01))
  with pytest.raises(ValueError, match="execute"):
    plan.cem(execute="median")
  with pytest.raises(ValueError, match="num_directions"):
    plan.random_directions(num_directions=0)
  with pytest.raises(ValueError, match="step_rot"):
    plan.random_directions(step_rot=-0.1)
  seeds = failed_seeds(M)
  with pytest.raises(ValueError, match="max_steps"):
    plan.run_searches(p, seeds, jax.random.key(0), smooth_score, simulate, max_steps=0)
  with pytest.raises(ValueError, match="initial_actions"):
    plan.run_searches(p, seeds[0], jax.random.key(0), smooth_score, simulate)
  with pytest.raises(ValueError, match="non-finite"):
    plan.run_searches(p, np.full((M, 6), np.nan), jax.random.key(0), smooth_score, simulate)
  with pytest.raises(ValueError, match="non-finite"):
    p.init(jnp.full(6, jnp.inf))
  with pytest.raises(ValueError, match="score_fn"):
    plan.run_searches(p, seeds, jax.random.key(0), lambda a: smooth_score(a)[:5], simulate)
  with pytest.raises(ValueError, match="execute_fn"):
    plan.run_searches(p, seeds, jax.random.key(0), smooth_score, lambda a: simulate(a)[:1])
