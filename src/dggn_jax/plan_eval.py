"""Planning success in simulation, the layout of the paper's Table III.

For every test scene and seed of the balanced evaluation sets, ``repeats`` searches start from
failed grasps of that seed (a different failed perturbation each), each seeing the scene from a
different azimuth at one elevation. A search scores its candidates with an outcome network (the
view's RGBD and the candidate action) and executes every step's pose in the labelling trial; it
succeeds if any executed pose does within ``max_steps`` (paper: 10 directions, 20 steps, 8 repeats).
All searches of all scenes run at once: each step scores every candidate in network calls of a
fixed batch and executes, in one simulator call, the pose of every search yet to succeed.
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np

from dggn_jax import plan
from dggn_jax.evaluate import category_percent, grouped_logits
from dggn_jax.models import preprocess_rgbd
from dggn_jax.objects.asset import NOT_CATEGORIES
from dggn_jax.stats import mean_std, wilson_interval
from dggn_jax.train.steps import SceneViews


@dataclasses.dataclass
class Searches:
  """M searches: where each starts, in which scene and from which view."""
  scene: np.ndarray  # (M,) index into the views' scenes
  view: np.ndarray  # (M,) view index of the scene the search sees
  seed: np.ndarray  # (M,) seed index within its scene
  initial_action: np.ndarray  # (M, 6) a failed grasp of that seed


def make_searches(shards: list[dict], view_angles: np.ndarray, *, repeats: int, elevation: float,
                  max_seeds_per_scene: int = 0, seed: int = 0) -> Searches:
  """Searches from the evaluation shards (one per scene, in the views' scene order).

  shards[i]: arrays of scene i's balanced shard (``seed_index``, ``action``, ``label``, ``valid``).
  Repeat r of a seed sees azimuth r (mod the rig's azimuths) at ``elevation`` and starts from a
  failed grasp of the seed drawn without replacement (with replacement if it has fewer failures).
  """
  views = np.flatnonzero(np.isclose(view_angles[:, 1], elevation))
  if len(views) == 0:
    raise ValueError(f"no views at elevation {elevation} (have {sorted(set(view_angles[:, 1].tolist()))})")
  if repeats < 1:
    raise ValueError(f"repeats must be >= 1, got {repeats}")
  rng = np.random.default_rng(seed)
  out = {"scene": [], "view": [], "seed": [], "initial_action": []}
  for i, sh in enumerate(shards):
    failed = (np.asarray(sh["label"]) == 0) & np.asarray(sh["valid"], bool)
    seed_ids = np.unique(np.asarray(sh["seed_index"])[failed])
    if max_seeds_per_scene > 0:
      seed_ids = seed_ids[:max_seeds_per_scene]
    for s in seed_ids:
      rows = np.flatnonzero(failed & (np.asarray(sh["seed_index"]) == s))
      pick = rng.choice(rows, repeats, replace=len(rows) < repeats)
      for r, row in enumerate(pick):
        out["scene"].append(i)
        out["view"].append(int(views[r % len(views)]))
        out["seed"].append(int(s))
        out["initial_action"].append(np.asarray(sh["action"][row], np.float64))
  if not out["scene"]:
    raise ValueError("the evaluation shards hold no failed grasps to start planning from; label "
                     "the test split's balanced sets first (dggn reproduce --stages eval_label)")
  return Searches(scene=np.asarray(out["scene"]), view=np.asarray(out["view"]),
                  seed=np.asarray(out["seed"]), initial_action=np.stack(out["initial_action"]))


def make_planner(name: str, cfg) -> plan.Planner:
  """A planner from the recipe's [plan] section (``dggn_jax.recipe.PlanSection``)."""
  if name == "random_directions":
    return plan.random_directions(cfg.num_directions)
  if name == "cem":
    return plan.cem(cfg.cem_population, cfg.cem_elites)
  raise ValueError(f"unknown planner {name!r}; choose random_directions or cem")


def make_score_fn(graphdef, params, views: SceneViews, searches: Searches, num_candidates: int,
                  batch: int = 256):
  """score_fn (M * K, 6) -> (M * K,) logits for ``plan.run_searches``: search m's candidates scored
  from its own view; the shape network runs once per search (``DGGN.predict_grouped``), in calls
  of ``batch`` candidates (``evaluate.grouped_logits``)."""
  s, v = searches.scene, searches.view
  m = len(s)
  rgbd = preprocess_rgbd(views.rgb[s, v], views.depth[s, v], views.near, views.far)  # once, not per step
  view, proj = views.view[s, v], views.projection[s, v]
  observe = lambda rows: (rgbd[rows], view[rows], proj[rows])

  return lambda cands: grouped_logits(graphdef, params, observe,
                                      np.asarray(cands, np.float32).reshape(m, num_candidates, 6), batch).reshape(-1)


class _Timed:
  """A function that sums its wall time (``seconds``)."""

  def __init__(self, fn):
    self.fn, self.seconds = fn, 0.0

  def __call__(self, *args):
    t0 = time.perf_counter()
    try:
      return self.fn(*args)
    finally:
      self.seconds += time.perf_counter() - t0


def skip_succeeded(execute, m: int):
  """An ``execute_fn`` for ``plan.run_searches`` that simulates only the searches yet to succeed.

  execute(rows (n,), actions (n, 6)) -> (n,) successes of searches ``rows``. A search that has
  succeeded is frozen and re-executes its successful pose (``run_searches``), whose outcome is
  known: it is not simulated again. ``.grasps`` counts the poses simulated.
  """
  done = np.zeros(m, bool)

  def run(actions):
    ok = done.copy()
    rows = np.flatnonzero(~done)
    if len(rows):
      ok[rows] = np.asarray(execute(rows, np.asarray(actions)[rows]), bool)
    run.grasps += len(rows)
    done[:] |= ok
    return ok

  run.grasps = 0
  return run


def run_planning(graphdef, params, views: SceneViews, searches: Searches, planner: plan.Planner,
                 execute, *, max_steps: int, key, batch: int = 256) -> tuple[plan.PlanResult, dict]:
  """Every search at once. execute(scene_index (n,), actions (n, 6)) -> (n,) bool successes.

  Returns the result and where the time went: ``score_s`` (network calls, compile included),
  ``execute_s`` (simulator calls) and ``grasps`` (poses simulated; searches that have succeeded
  are not simulated again).
  """
  score = _Timed(make_score_fn(graphdef, params, views, searches, planner.num_candidates, batch))
  run = skip_succeeded(lambda rows, a: execute(searches.scene[rows], a), len(searches.scene))
  timed_run = _Timed(run)
  result = plan.run_searches(planner, searches.initial_action, key, score, timed_run, max_steps=max_steps)
  return result, {"score_s": round(score.seconds, 2), "execute_s": round(timed_run.seconds, 2),
                  "grasps": int(run.grasps), "steps": int(result.num_steps)}


def success_table(result: plan.PlanResult, searches: Searches, scene_categories) -> dict:
  """{category: success %, ..., "all": %, "searches": M, "successes": k, "mean_steps_to_success": ...}."""
  ok = np.asarray(result.success, bool)
  row = category_percent(ok, np.asarray(scene_categories)[searches.scene])
  row["searches"] = int(len(ok))
  row["successes"] = int(ok.sum())
  steps = result.first_success_step[ok] + 1
  row["mean_steps_to_success"] = float(steps.mean()) if len(steps) else None
  return row


def pooled_row(rows: list[dict]) -> dict:
  """One planning row over training seeds (``success_table`` rows of the same searches): each
  category's mean success %, and under "spread" the std over seeds per column, the Wilson 95 %
  interval (in %) of the pooled "all" rate and its trials (searches x seeds); "seconds" is their sum."""
  cols = [c for c in rows[0] if c == "all" or c not in NOT_CATEGORIES]
  spread = {c: mean_std([r[c] for r in rows if c in r]) for c in cols}
  out = {c: m for c, (m, _) in spread.items()}
  searches = int(rows[0]["searches"])
  if any(int(r["searches"]) != searches for r in rows):
    raise ValueError("pooled_row needs rows of the same searches (one per training seed)")
  successes = sum(int(r["successes"]) for r in rows)
  trials = searches * len(rows)
  lo, hi = wilson_interval(successes, trials)
  steps = [r["mean_steps_to_success"] for r in rows if r.get("mean_steps_to_success") is not None]
  out.update(searches=searches, successes=successes, seconds=round(sum(r.get("seconds", 0.0) for r in rows), 2),
             mean_steps_to_success=float(np.mean(steps)) if steps else None,
             spread={"std": {c: sd for c, (_, sd) in spread.items()},
                     "interval": [100 * lo, 100 * hi], "trials": trials, "seeds": len(rows)})
  return out


def relative_improvement(ours: dict, base: dict) -> dict:
  """(ours - base) / base per column, in percent (the paper's 'relative improvement' row)."""
  return {c: (100.0 * (ours[c] - base[c]) / base[c] if base[c] > 0 else None)
          for c in ours if c in base and (c == "all" or c not in NOT_CATEGORIES)}
