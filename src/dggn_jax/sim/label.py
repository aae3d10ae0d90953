"""The labelling job: scenes -> seed grasps -> perturbations -> batched MJX trials -> shards.

Sharded by scene. Each shard's randomness comes from ``shard_seed(seed, scene_id)`` alone, so any
worker reproduces any shard bit for bit; each shard is written atomically, a re-run skips shards
that exist (and refuses to mix in shards labelled with other settings), so a killed job loses at
most the shard in flight.

Grasps are spread over all local devices: a ``Mesh`` with one ``data`` axis, the batch sharded along
it and the model replicated (``BatchLabeller``).
"""

from __future__ import annotations

import dataclasses
import functools
import math
import time
import zlib
from pathlib import Path
from typing import TYPE_CHECKING, Sequence

import numpy as np
from tqdm import tqdm

from dggn_jax.data.schema import SCHEMA_VERSION, shard_name
from dggn_jax.data.shards import read_shard, write_shard
from dggn_jax.objects.asset import ObjectAsset
from dggn_jax.scene import ObjectPose
from dggn_jax.sim.gripper import GripperSpec
from dggn_jax.sim.model import build_trial_model
from dggn_jax.sim.reference import run_reference
from dggn_jax.sim.seeds import (POS_STD, ROT_STD, antipodal_seeds, balanced_selection, perturb,
                                verified_seeds)
from dggn_jax.sim.settings import BACKENDS, LABEL_SETTINGS, TrialSettings

# JAX and MJX are imported where the MJX path uses them: the C MuJoCo labelling workers (spawned
# processes) import this module, in 0.55 s without them instead of about 7 s with them (2 cores).
if TYPE_CHECKING:
  import jax

Scene = tuple[str, ObjectAsset, ObjectPose]

MJX_ROW = 128  # grasps per row of a multi-scene MJX batch (one scene per row)
POOL_MIN_SCENES = 8  # fewer scenes are prepared in-process: a spawn pool's start-up costs seconds
# MJX: a structure group is simulated (and its shards written) in chunks of scenes of about this
# many full calls, so a killed job loses at most a chunk in flight, not a whole group (a group can
# take minutes). All chunks of a group share its one compiled program.
CHUNK_CALLS = 4


@dataclasses.dataclass(frozen=True)
class LabelJob:
  """What is labelled per scene. ``balanced`` builds the paper's evaluation sets instead."""
  num_seeds: int = 10
  per_seed: int = 100  # perturbations per seed (paper: 100)
  balanced: bool = False  # per seed, per_seed grasps half of which succeed
  oversample: int = 10  # balanced: at most this many perturbations drawn per kept grasp
  oversample_round: int = 2  # balanced: drawn per kept grasp in each round (see _more_draws)
  batch_size: int = 1024  # grasps per device call (a multiple of the device count)
  # "mjx": batched MJX on all local devices (GPU). "mujoco": the same trial in C MuJoCo on
  # ``processes`` CPU processes (default all cores) - on a CPU-only machine this is far faster
  # (measured here: MJX 2-16 grasps/s after a 30-110 s compile per object, C ~75-100/s per core).
  # "warp": MJX's Warp implementation (dggn_jax.sim.warp; needs warp-lang, NVIDIA GPU or Warp's
  # CPU device) in this process, scenes in groups of up to warp.GROUP_OBJECTS objects on one
  # model (one compile per group, batches filled across its scenes; seed sampling on
  # ``processes`` CPU processes).
  # Perturbation of the seeds: the appendix's 5 cm and 20 degrees (Euler) by default.
  pos_std: float = POS_STD  # metres
  rot_std: float = ROT_STD  # radians
  backend: str = "mjx"
  processes: int = 0  # worker processes, 0 = all cores ("mujoco": trials; "mjx": seed sampling)
  # True: seeds are sampled from the antipodal and top-pinch families and kept only if the
  # unperturbed grasp succeeds in the C MuJoCo trial (``seeds.verified_seeds``), as a human
  # demonstration does. False: the antipodal sampler alone, unverified (shards from before the
  # field existed were made so, and compare equal to such a job).
  verify_seeds: bool = True

  def __post_init__(self):
    for name, unit in (("pos_std", "metres"), ("rot_std", "radians")):
      v = getattr(self, name)
      if not (math.isfinite(v) and v >= 0):
        raise ValueError(f"LabelJob.{name} (the perturbation std, in {unit}) must be finite and >= 0, got {v}")
    if int(self.processes) < 0:
      raise ValueError(f"LabelJob.processes must be >= 0 (0 = all cores), got {self.processes}")
    if not isinstance(self.verify_seeds, (bool, np.bool_)):
      raise ValueError(f"LabelJob.verify_seeds must be True or False, got {self.verify_seeds!r}")
    object.__setattr__(self, "verify_seeds", bool(self.verify_seeds))  # one stored form (JSON)
    if self.backend not in BACKENDS:
      raise ValueError(f"LabelJob.backend must be one of {BACKENDS}, got {self.backend!r}")
    for name in ("num_seeds", "per_seed", "oversample", "oversample_round", "batch_size"):
      if int(getattr(self, name)) < 1:
        raise ValueError(f"LabelJob.{name} must be >= 1, got {getattr(self, name)}")
    if self.balanced and self.per_seed % 2:
      raise ValueError(f"balanced sets need an even per_seed, got {self.per_seed}")
    if self.oversample_round > self.oversample:
      raise ValueError(f"LabelJob.oversample_round ({self.oversample_round}) must be <= oversample "
                       f"({self.oversample})")

  @property
  def draws_per_seed(self) -> int:
    """Perturbations drawn per seed before any labelling (balanced: a round's worth)."""
    return self.per_seed * (self.oversample_round if self.balanced else 1)

  def to_dict(self) -> dict:
    return dataclasses.asdict(self)


def shard_seed(seed: int, scene_id: str) -> int:
  """The shard's own 63-bit seed, from the global seed and the scene id only."""
  ss = np.random.SeedSequence([int(seed) & 0xFFFFFFFF, zlib.crc32(str(scene_id).encode())])
  return int(ss.generate_state(2, np.uint64)[0] >> np.uint64(1))


@functools.lru_cache(maxsize=None)
def _batched_trial(devices: tuple) -> tuple:
  """(jitted vmapped trial, batch sharding, replicated sharding) for a device tuple; one per device
  set, so every scene with same-sized collision meshes reuses the compiled program."""
  import jax
  from jax.sharding import Mesh, NamedSharding, PartitionSpec
  from dggn_jax.sim.trial import trial
  mesh = Mesh(np.array(devices), ("data",))
  batch, replicated = NamedSharding(mesh, PartitionSpec("data")), NamedSharding(mesh, PartitionSpec())
  fn = jax.jit(jax.vmap(trial, in_axes=(None, 0)), in_shardings=(replicated, batch),
               out_shardings=batch)
  return fn, batch, replicated


class BatchLabeller:
  """Labels actions (N, 6) of one trial model in fixed-size batches sharded over ``devices``.

  Every call uses the same batch shape (the last batch is padded with copies of the first action
  and the padding dropped), so one compilation serves a whole scene. A trial made with
  ``TrialSettings.early_exit`` runs phase by phase (``multi.MultiSceneLabeller`` with one row of
  ``batch_size`` grasps per call), each phase's batches holding only the undecided grasps.
  """

  def __init__(self, mjx_trial, batch_size: int, devices: Sequence[jax.Device] | None = None):
    import jax
    from dggn_jax.sim.multi import MultiSceneLabeller
    devices = tuple(devices or jax.devices())
    if batch_size % len(devices):
      raise ValueError(f"batch_size {batch_size} must be a multiple of the {len(devices)} devices")
    self._fn, self.batch_sharding, replicated = _batched_trial(devices)
    self.batch_size = int(batch_size)
    self._staged = MultiSceneLabeller(self.batch_size, 1, devices) if mjx_trial.early_exit else None
    self.mjx_trial = mjx_trial if self._staged else jax.device_put(mjx_trial, replicated)

  def __call__(self, actions: np.ndarray) -> dict[str, np.ndarray]:
    import jax
    from dggn_jax.sim.trial import TrialResult
    actions = np.asarray(actions, np.float32)
    if actions.ndim != 2 or actions.shape[1] != 6:
      raise ValueError(f"actions must be (N, 6), got {actions.shape}")
    if self._staged is not None:
      return self._staged([self.mjx_trial], [actions])[0]
    out: list[TrialResult] = []
    for i in range(0, len(actions), self.batch_size):
      chunk = actions[i:i + self.batch_size]
      n = len(chunk)
      if n < self.batch_size:
        chunk = np.concatenate([chunk, np.repeat(chunk[:1], self.batch_size - n, 0)])
      res = self._fn(self.mjx_trial, jax.device_put(chunk, self.batch_sharding))
      out.append(jax.tree.map(lambda x: np.asarray(x)[:n], res))
    if not out:
      return {k: np.zeros(0, bool) for k in ("success", "valid", "in_collision", "held")}
    return {f.name: np.concatenate([getattr(r, f.name) for r in out])
            for f in dataclasses.fields(TrialResult)}


def _pose_dict(p: ObjectPose) -> dict:
  return {"pos": [float(x) for x in p.pos], "quat": [float(x) for x in p.quat]}


@dataclasses.dataclass
class _Prepared:
  """A scene made ready for simulation: its seeds, the perturbed grasps, and its random state."""
  scene_id: str
  object_meta: dict
  pose: ObjectPose
  settled_pose: ObjectPose
  shard_seed: int
  rng: np.random.Generator  # continues after the perturbations (balanced selection draws from it)
  seeds: np.ndarray
  actions: np.ndarray  # (N, 6) float32
  seed_index: np.ndarray  # (N,) int32
  mjx_trial: object = None  # MjxTrial with host (NumPy) leaves, backend "mjx" only
  seed_counts: dict = dataclasses.field(default_factory=dict)  # verify_seeds: candidates, unverified


def _prepare(scene: Scene, settings: TrialSettings, seed: int, job: LabelJob, gripper: GripperSpec,
             with_mjx: bool) -> tuple[_Prepared, object]:
  """(prepared scene, its TrialModel): settle, sample seeds, perturb; all C MuJoCo / NumPy."""
  scene_id, asset, pose = scene
  sseed = shard_seed(seed, scene_id)
  rng = np.random.default_rng(sseed)
  tm = build_trial_model(asset, pose, gripper, settings)
  counts = {}
  if job.verify_seeds:  # serial C trials: _prepare may run in a pool worker, which cannot fork
    seeds, counts = verified_seeds(tm, asset, job.num_seeds, rng, processes=1)
  else:
    seeds = antipodal_seeds(tm, asset, job.num_seeds, rng)
  if len(seeds):
    actions, seed_index = perturb(seeds, job.draws_per_seed, rng, pos_std=job.pos_std, rot_std=job.rot_std)
  else:
    actions, seed_index = np.zeros((0, 6)), np.zeros(0, np.int32)
  mt = None
  if with_mjx:
    import jax
    from dggn_jax.sim.trial import make_mjx_trial
    mt = jax.tree.map(np.asarray, make_mjx_trial(tm))
  prep = _Prepared(str(scene_id), asset.metadata(), pose, tm.settled_pose, sseed, rng, seeds,
                   actions.astype(np.float32), seed_index.astype(np.int32), mt, counts)
  return prep, tm


def _prepare_mjx(args) -> _Prepared:
  return _prepare(*args, with_mjx=True)[0]


def _finish(p: _Prepared, res: dict, settings: TrialSettings, gripper: GripperSpec, job: LabelJob,
            seed: int) -> tuple[dict, dict]:
  """Shard arrays and metadata from a prepared scene and its trial results."""
  actions, seed_index = p.actions, p.seed_index
  drawn = len(actions)
  dropped = np.zeros(0, np.int64)
  if job.balanced and len(actions):
    keep, dropped = balanced_selection(res["success"], res["valid"], seed_index, job.per_seed, p.rng)
    actions, seed_index = actions[keep], seed_index[keep]
    res = {k: np.asarray(v)[keep] for k, v in res.items()}
  n = len(actions)
  arrays = {
      "scene_id": np.full(n, p.scene_id), "seed_index": seed_index.astype(np.int32),
      "action": actions.astype(np.float32), "label": np.asarray(res["success"], np.uint8),
      "valid": np.asarray(res["valid"], bool), "in_collision": np.asarray(res["in_collision"], bool),
      "seeds": p.seeds.astype(np.float32).reshape(-1, 6)}
  meta = {
      "schema_version": SCHEMA_VERSION, "scene_id": p.scene_id, "object": p.object_meta,
      "scene_pose": _pose_dict(p.pose), "settled_pose": _pose_dict(p.settled_pose),
      "settings": settings.to_dict(), "gripper": gripper.to_dict(), "job": job.to_dict(),
      "seed": int(seed), "shard_seed": p.shard_seed, "dropped_seeds": [int(s) for s in dropped],
      "counts": {"grasps": n, "successes": int(arrays["label"].sum()),
                 "invalid": int((~arrays["valid"]).sum()),
                 "in_collision": int(arrays["in_collision"].sum()), "seeds_found": len(p.seeds),
                 "drawn": drawn,
                 "seeds_wanted": job.num_seeds, **p.seed_counts}}
  return arrays, meta


_NO_RESULTS = {"success": np.zeros(0, bool), "valid": np.zeros(0, bool), "in_collision": np.zeros(0, bool)}


def _more_draws(p: _Prepared, res: dict, job: LabelJob) -> tuple[np.ndarray, np.ndarray]:
  """Balanced sets, the next round for one scene: (actions, seed_index) of its seeds still short.

  A seed needs ``per_seed / 2`` valid successes and as many failures. Each round gives every seed
  still short ``per_seed * oversample_round`` more draws, until it has enough, has had
  ``per_seed * oversample`` draws, or cannot get there: when its successes (or failures) so far,
  scaled to the full ``per_seed * oversample`` draws, stay below what it needs, it is given up
  (``balanced_selection`` then drops it). Seeds whose grasps succeed often stop after one round,
  so the job draws a fraction of the fixed ``oversample`` it drew before (the same sets' quality:
  every kept seed still has its 50/50 split drawn from at least ``per_seed * oversample_round``).
  """
  half, cap = job.per_seed // 2, job.per_seed * job.oversample
  step = job.per_seed * job.oversample_round
  success, valid = np.asarray(res["success"], bool), np.asarray(res["valid"], bool)
  actions, index = [], []
  for s in range(len(p.seeds)):
    mine = p.seed_index == s
    drawn = int(mine.sum())
    pos = int((mine & valid & success).sum())
    neg = int((mine & valid & ~success).sum())
    if (pos >= half and neg >= half) or drawn >= cap or drawn == 0:
      continue
    if min(pos, neg) * cap < half * drawn:  # even at the full budget it would stay short
      continue
    a, _ = perturb(p.seeds[s:s + 1], min(step, cap - drawn), p.rng, pos_std=job.pos_std,
                   rot_std=job.rot_std)
    actions.append(a.astype(np.float32))
    index.append(np.full(len(a), s, np.int32))
  if not actions:
    return np.zeros((0, 6), np.float32), np.zeros(0, np.int32)
  return np.concatenate(actions), np.concatenate(index)


def _simulate(prepared: list[_Prepared], job: LabelJob, simulate) -> list[dict]:
  """Trial results of every prepared scene; balanced jobs draw further rounds (``_more_draws``),
  appended to each scene's actions. ``simulate(indices, actions)`` -> results per index."""
  todo = [k for k, p in enumerate(prepared) if len(p.actions)]
  results = {k: dict(_NO_RESULTS) for k in range(len(prepared))}
  results.update(zip(todo, simulate(todo, [prepared[k].actions for k in todo])))
  while job.balanced:
    more = {k: _more_draws(prepared[k], results[k], job) for k in todo}
    more = {k: v for k, v in more.items() if len(v[0])}
    if not more:
      break
    new = simulate(list(more), [a for a, _ in more.values()])
    for (k, (a, si)), res in zip(more.items(), new):
      p = prepared[k]
      p.actions, p.seed_index = np.concatenate([p.actions, a]), np.concatenate([p.seed_index, si])
      results[k] = {f: np.concatenate([np.asarray(results[k][f]), np.asarray(res[f])]) for f in _NO_RESULTS}
  return [{f: np.asarray(results[k][f]) for f in _NO_RESULTS} for k in range(len(prepared))]


def label_scene(scene: Scene, settings: TrialSettings, seed: int, job: LabelJob,
                gripper: GripperSpec = GripperSpec(), devices=None,
                processes: int | None = None) -> tuple[dict, dict]:
  """Label one scene; returns (shard arrays, shard metadata) as ``dggn_jax.data.schema`` says.

  ``processes`` overrides ``job.processes`` for the C MuJoCo backend (the labels do not depend on
  it; ``label_scenes`` passes 1 when it already runs one scene per worker process).
  """
  prep, tm = _prepare(scene, settings, seed, job, gripper, with_mjx=False)
  if job.backend == "mujoco":
    run = lambda a: run_reference(tm, a, processes=processes or job.processes or None)
  elif job.backend == "warp":
    from dggn_jax.sim.warp import WarpLabeller
    run = WarpLabeller(tm, job.batch_size)
  else:
    from dggn_jax.sim.trial import make_mjx_trial
    run = BatchLabeller(make_mjx_trial(tm), job.batch_size, devices)
  try:
    res = _simulate([prep], job, lambda idx, acts: [run(a) for a in acts])[0]
  finally:
    if job.backend == "warp":
      run.close()
  return _finish(prep, res, settings, gripper, job, seed)


def _same_config(meta: dict, settings: TrialSettings, gripper: GripperSpec, job: LabelJob,
                 seed: int) -> bool:
  return (_same_settings(meta.get("settings"), settings) and meta.get("gripper") == gripper.to_dict()
          and _same_job(meta.get("job"), job) and meta.get("seed") == int(seed))


def _same_job(stored, job: LabelJob) -> bool:
  """A shard's job equals ``job``; one written before ``verify_seeds`` existed counts as
  ``verify_seeds=False`` (its seeds were not verified), any other missing field does not match."""
  if not isinstance(stored, dict):
    return False
  if "verify_seeds" not in stored:
    stored = {**stored, "verify_seeds": False}
  return stored == job.to_dict()


def _same_settings(stored, settings: TrialSettings) -> bool:
  """A shard's settings equal ``settings``; a field added since it was written counts at its
  default (so a new knob does not relabel finished work)."""
  try:
    return isinstance(stored, dict) and TrialSettings.from_dict(stored) == settings
  except (TypeError, ValueError):
    return False


def label_scenes(scenes: Sequence[Scene], out_dir, settings: TrialSettings = LABEL_SETTINGS,
                 seed: int = 0, *, job: LabelJob = LabelJob(), gripper: GripperSpec = GripperSpec(),
                 devices=None, progress: bool = True, stats: dict | None = None) -> list[Path]:
  """Label every scene into ``out_dir/shard_<scene_id>.npz``; returns all shard paths in order.

  A shard that exists with the same settings, gripper, job and seed is skipped (resume); one that
  exists with different ones raises ValueError (delete it or pick another ``out_dir``); an
  unreadable one is relabelled. ``stats``, if given, receives the MJX backend's timings: seconds
  preparing scenes (seed sampling) and per structure group the labeller's log.
  """
  out_dir = Path(out_dir)
  out_dir.mkdir(parents=True, exist_ok=True)
  ids = [str(s[0]) for s in scenes]
  if len(set(ids)) != len(ids):
    raise ValueError("scene ids must be unique")
  paths = [out_dir / shard_name(i) for i in ids]
  todo = []
  for scene, path in zip(scenes, paths):
    if path.exists():
      try:
        _, meta = read_shard(path)
      except ValueError:
        todo.append((scene, path))
        continue
      if not _same_config(meta, settings, gripper, job, seed):
        raise ValueError(f"{path} was labelled with other settings/gripper/job/seed; delete it or "
                         "use another output directory")
      continue
    todo.append((scene, path))
  draws = job.per_seed * job.num_seeds * (job.oversample if job.balanced else 1)
  bar = tqdm(total=len(todo) * draws, unit="grasp", disable=not progress, desc="label",
             dynamic_ncols=True)
  done = succ = kept = 0
  start = time.perf_counter()
  for path, (arrays, meta) in _labelled(todo, settings, seed, job, gripper, devices, progress, stats):
    write_shard(path, arrays, meta)
    done += meta["counts"]["drawn"]
    succ += meta["counts"]["successes"]
    kept += meta["counts"]["grasps"]
    rate = done / max(time.perf_counter() - start, 1e-9)
    bar.update(meta["counts"]["drawn"])
    bar.set_postfix(grasps_per_s=f"{rate:.0f}", success=f"{succ / max(kept, 1):.3f}")
  bar.close()
  return paths


def _label_one(args):
  scene, path, settings, seed, job, gripper = args
  return path, label_scene(scene, settings, seed, job, gripper, processes=1)


def _row_size(batch_size: int, ndev: int) -> int:
  """Grasps per row of the multi-scene batch: 128 when it divides the batch, else the batch."""
  return MJX_ROW if batch_size % MJX_ROW == 0 and MJX_ROW % ndev == 0 else batch_size


def _prepared_in_pool(fn, args: list, procs: int, progress: bool) -> list:
  """``fn`` (a scene's C MuJoCo / NumPy preparation) of every ``args``, on a spawned process pool
  when there are several processes and enough scenes, kept off the GPU."""
  import multiprocessing as mp
  import os
  if procs <= 1 or len(args) < POOL_MIN_SCENES:
    return [fn(a) for a in args]
  ctx = mp.get_context("spawn")
  saved = os.environ.get("JAX_PLATFORMS")
  os.environ["JAX_PLATFORMS"] = "cpu"  # workers only run C MuJoCo and NumPy: keep them off the GPU
  try:
    with ctx.Pool(min(procs, len(args))) as pool:
      return list(tqdm(pool.imap(fn, args), total=len(args), desc="seeds", unit="scene",
                       dynamic_ncols=True, disable=not progress, position=1, leave=False))
  finally:
    if saved is None:
      os.environ.pop("JAX_PLATFORMS", None)
    else:
      os.environ["JAX_PLATFORMS"] = saved


def _mjx_labelled(todo, settings, seed, job, gripper, devices, procs, progress, stats):
  """MJX: prepare every scene (C MuJoCo seeds, on a CPU process pool when there are several),
  then label all of them with one ``MultiSceneLabeller``, structure group after structure group,
  so every call is full and every group compiles once; a group's shards are yielded (written)
  as soon as it is done."""
  import jax
  from dggn_jax.sim.multi import MultiSceneLabeller, group_by_structure
  args = [(sc, settings, seed, job, gripper) for sc, _ in todo]
  t0 = time.perf_counter()
  prepared = _prepared_in_pool(_prepare_mjx, args, procs, progress)
  devices = tuple(devices or jax.devices())
  row = _row_size(job.batch_size, len(devices))
  labeller = MultiSceneLabeller(row, max(1, job.batch_size // row), devices)
  trials = [p.mjx_trial for p in prepared]
  if stats is not None:
    stats.update(prepare_s=round(time.perf_counter() - t0, 2), groups=labeller.log)
  for group in group_by_structure(trials):
    labeller.reserve([trials[i] for i in group])  # one padding, one program for all its chunks
    for chunk in _chunks(group, [len(prepared[i].actions) for i in group], row,
                         CHUNK_CALLS * labeller.rows_per_call):
      results = _simulate([prepared[i] for i in chunk], job,
                          lambda idx, acts, chunk=chunk: labeller([trials[chunk[k]] for k in idx], acts))
      for i, res in zip(chunk, results):
        yield todo[i][1], _finish(prepared[i], res, settings, gripper, job, seed)


def _prepare_warp(args) -> tuple:
  return _prepare(*args, with_mjx=False)


def _warp_labelled(todo, settings, seed, job, gripper, procs, progress):
  """MJX-Warp: prepare every scene (C MuJoCo seeds, on a CPU process pool when there are several),
  then label them in groups of up to ``warp.GROUP_OBJECTS`` distinct objects, each group on one
  model (``warp.WarpGroupLabeller``: one compile per group, batches filled across its scenes);
  a group's shards are yielded (written) as soon as it is done."""
  import threading
  from dggn_jax.sim.warp import WarpGroupLabeller, group_scenes
  args = [(sc, settings, seed, job, gripper) for sc, _ in todo]
  groups = group_scenes([sc[1] for sc, _ in todo])
  # On a GPU the first group's labeller is built and warmed up (compiled, MuJoCo Warp's kernels
  # loaded) in a thread while the seeds are sampled on the CPU (a process pool; nothing else is
  # on the GPU then). A daemon thread: a failed or interrupted sampling does not wait for it.
  box: dict = {}
  warm = None
  if _warm_up_pays():
    scenes = [todo[i][0] for i in groups[0]]

    def work():
      try:
        box["labeller"] = _warmed_up_labeller(scenes, settings, gripper, job.batch_size,
                                              len(scenes) * job.num_seeds * job.draws_per_seed)
      except BaseException as e:  # noqa: BLE001 - raised in the labelling thread below
        box["error"] = e

    warm = threading.Thread(target=work, name="dggn-warp-warm-up", daemon=True)
    warm.start()
  prepared = _prepared_in_pool(_prepare_warp, args, procs, progress)
  ahead = {}  # the other groups' labellers, warmed up too before any labels (on a GPU)
  try:
    if warm is not None:
      ahead = {k + 1: v for k, v in _warmed_up_ahead(groups[1:], prepared, [sc[1] for sc, _ in todo],
                                                      job.batch_size).items()}
      warm.join()
      if "error" in box:
        raise box["error"]
      ahead[0] = box.pop("labeller")
      from dggn_jax.sim.warp_kernels import wait_for_compiles
      wait_for_compiles()  # (the pipeline's early compile may hold modules of another model)
    for g, group in enumerate(groups):
      # closed when done: the next group's programs would otherwise add their graphs to this one's
      with ahead.pop(g, None) or WarpGroupLabeller([prepared[i][1] for i in group],
                                                   [todo[i][0][1] for i in group], job.batch_size) as labeller:
        preps = [prepared[i][0] for i in group]
        results = _simulate(preps, job, lambda idx, acts: labeller(list(idx), acts))
      for i, res in zip(group, results):
        yield todo[i][1], _finish(prepared[i][0], res, settings, gripper, job, seed)
  finally:
    if box.get("labeller") is not None:  # (the first group's, if a later group's warm-up failed)
      ahead.setdefault(0, box.pop("labeller"))
    for labeller in ahead.values():  # (a failure or an interrupt: those not reached)
      labeller.close()


def _warmed_up_ahead(groups: list[list[int]], prepared: list, assets: list, batch_size: int,
                     threads: int = 4) -> dict:
  """{k: the WarpGroupLabeller of ``groups[k]``, warmed up for its grasps (``WarpLabeller.
  warm_up``: its model's kernels loaded, the programs its labelling starts with compiled)}, on
  ``threads`` threads: while the first group's warm-up still waits for MuJoCo Warp's kernels, and
  before any group labels (a program compiling beside a labelling would put work on the GPU during
  its Warp graph captures). Without it each group compiled its programs when it came, the GPU
  idle meanwhile."""
  import threading
  from dggn_jax.sim.warp import WarpGroupLabeller
  todo, lock, done, failed = list(enumerate(groups)), threading.Lock(), {}, []

  def work():  # daemon threads: an interrupted run does not wait for their compiles
    while True:
      with lock:
        if not todo or failed:
          return
        k, group = todo.pop(0)
      labeller = None
      try:
        labeller = WarpGroupLabeller([prepared[i][1] for i in group], [assets[i] for i in group], batch_size)
        n = sum(len(prepared[i][0].actions) for i in group)
        if n:
          labeller.warm_up(n)
        with lock:
          done[k] = labeller
      except BaseException as e:  # noqa: BLE001 - raised below, in the labelling thread
        if labeller is not None:
          labeller.close()
        with lock:
          failed.append(e)

  workers = [threading.Thread(target=work, name="dggn-warp-ahead", daemon=True)
             for _ in range(max(0, min(threads, len(groups))))]
  for t in workers:
    t.start()
  try:
    for t in workers:
      t.join()
  finally:
    if failed or any(t.is_alive() for t in workers):  # (an interrupt: the rest are not used)
      with lock:
        todo.clear()
        for labeller in done.values():
          labeller.close()
        done.clear()
  if failed:
    raise failed[0]
  return done


def _warm_up_pays() -> bool:
  """Whether to warm the first Warp group up beside the seed sampling: on a GPU, where Warp's
  first kernel loads take minutes; on Warp's CPU device the thread would take the pool's cores."""
  import jax
  return jax.default_backend() == "gpu"


def _warmed_up_labeller(scenes: list, settings: TrialSettings, gripper: GripperSpec, batch_size: int,
                        grasps: int | None = None):
  """The ``WarpGroupLabeller`` of ``scenes`` (their trial models built as ``_prepare`` builds
  them: deterministic, no seeds needed), warmed up (``WarpLabeller.warm_up``) for ``grasps``
  placement grasps (at most)."""
  from dggn_jax.sim.warp import WarpGroupLabeller
  tms = [build_trial_model(asset, pose, gripper, settings) for _, asset, pose in scenes]
  labeller = WarpGroupLabeller(tms, [asset for _, asset, _ in scenes], batch_size)
  labeller.warm_up(grasps)
  return labeller


def _chunks(items: list, sizes: list[int], row: int, rows: int) -> list[list]:
  """``items`` in order, cut into runs whose rows (ceil(size / row) each) reach ``rows``."""
  out, cur, n = [], [], 0
  for item, size in zip(items, sizes):
    cur.append(item)
    n += -(-int(size) // row)
    if n >= rows:
      out.append(cur)
      cur, n = [], 0
  return out + ([cur] if cur else [])


def _labelled(todo, settings, seed, job, gripper, devices, progress=False, stats=None):
  """(path, (arrays, meta)) of every scene to do, as each finishes.

  MJX: see ``_mjx_labelled``. C MuJoCo with several processes labels whole scenes in parallel,
  one per worker of one pool that lives for the whole job (a pool per scene would pay the
  workers' start-up, about a second each, for every scene; and a scene's seed sampling and
  settling are serial work that this spreads over the cores too). Each shard's labels depend on
  its own seed alone, so the order of completion does not change them.
  """
  import multiprocessing as mp
  import os
  procs = job.processes or os.cpu_count() or 1
  if job.backend == "mjx":
    yield from _mjx_labelled(todo, settings, seed, job, gripper, devices, procs, progress, stats)
    return
  if job.backend == "warp" and len(todo) > 1:
    yield from _warp_labelled(todo, settings, seed, job, gripper, procs, progress)
    return
  if procs == 1 or len(todo) < 2 or job.backend == "warp":  # warp: the GPU, from this process
    for scene, path in todo:
      yield path, label_scene(scene, settings, seed, job, gripper, devices)
    return
  ctx = mp.get_context("spawn")  # no fork of a process that has started JAX's threads
  with ctx.Pool(min(procs, len(todo))) as pool:
    yield from pool.imap_unordered(_label_one, [(sc, p, settings, seed, job, gripper) for sc, p in todo])
