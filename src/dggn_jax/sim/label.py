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
import time
import zlib
from pathlib import Path
from typing import Sequence

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec
from tqdm import tqdm

from dggn_jax.data.schema import SCHEMA_VERSION, shard_name
from dggn_jax.data.shards import read_shard, write_shard
from dggn_jax.objects.asset import ObjectAsset
from dggn_jax.scene import ObjectPose
from dggn_jax.sim.gripper import GripperSpec
from dggn_jax.sim.model import build_trial_model
from dggn_jax.sim.reference import run_reference
from dggn_jax.sim.seeds import POS_STD, ROT_STD, antipodal_seeds, balanced_selection, perturb
from dggn_jax.sim.settings import LABEL_SETTINGS, TrialSettings
from dggn_jax.sim.trial import TrialResult, make_mjx_trial, trial

Scene = tuple[str, ObjectAsset, ObjectPose]


@dataclasses.dataclass(frozen=True)
class LabelJob:
  """What is labelled per scene. ``balanced`` builds the paper's evaluation sets instead."""
  num_seeds: int = 10
  per_seed: int = 100  # perturbations per seed (paper: 100)
  balanced: bool = False  # per seed, per_seed grasps half of which succeed
  oversample: int = 10  # balanced: perturbations drawn per kept grasp before selecting
  batch_size: int = 1024  # grasps per device call (a multiple of the device count)
  # "mjx": batched MJX on all local devices (GPU). "mujoco": the same trial in C MuJoCo on
  # ``processes`` CPU processes (default all cores) - on a CPU-only machine this is far faster
  # (measured here: MJX 2-16 grasps/s after a 30-110 s compile per object, C ~75-100/s per core).
  # Perturbation of the seeds: the appendix's 5 cm and 20 degrees (Euler) by default.
  pos_std: float = POS_STD  # metres
  rot_std: float = ROT_STD  # radians
  backend: str = "mjx"
  processes: int = 0  # backend "mujoco": worker processes, 0 = all cores

  def __post_init__(self):
    if not (self.pos_std >= 0 and self.rot_std >= 0):
      raise ValueError(f"perturbation stds must be >= 0, got {self.pos_std}, {self.rot_std}")
    if self.backend not in ("mjx", "mujoco"):
      raise ValueError(f"LabelJob.backend must be 'mjx' or 'mujoco', got {self.backend!r}")
    for name in ("num_seeds", "per_seed", "oversample", "batch_size"):
      if int(getattr(self, name)) < 1:
        raise ValueError(f"LabelJob.{name} must be >= 1, got {getattr(self, name)}")
    if self.balanced and self.per_seed % 2:
      raise ValueError(f"balanced sets need an even per_seed, got {self.per_seed}")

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
  mesh = Mesh(np.array(devices), ("data",))
  batch, replicated = NamedSharding(mesh, PartitionSpec("data")), NamedSharding(mesh, PartitionSpec())
  fn = jax.jit(jax.vmap(trial, in_axes=(None, 0)), in_shardings=(replicated, batch),
               out_shardings=batch)
  return fn, batch, replicated


class BatchLabeller:
  """Labels actions (N, 6) of one trial model in fixed-size batches sharded over ``devices``.

  Every call uses the same batch shape (the last batch is padded with copies of the first action
  and the padding dropped), so one compilation serves a whole scene.
  """

  def __init__(self, mjx_trial, batch_size: int, devices: Sequence[jax.Device] | None = None):
    devices = tuple(devices or jax.devices())
    if batch_size % len(devices):
      raise ValueError(f"batch_size {batch_size} must be a multiple of the {len(devices)} devices")
    self._fn, self.batch_sharding, replicated = _batched_trial(devices)
    self.mjx_trial = jax.device_put(mjx_trial, replicated)
    self.batch_size = int(batch_size)

  def __call__(self, actions: np.ndarray) -> dict[str, np.ndarray]:
    actions = np.asarray(actions, np.float32)
    if actions.ndim != 2 or actions.shape[1] != 6:
      raise ValueError(f"actions must be (N, 6), got {actions.shape}")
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


def label_scene(scene: Scene, settings: TrialSettings, seed: int, job: LabelJob,
                gripper: GripperSpec = GripperSpec(), devices=None,
                processes: int | None = None) -> tuple[dict, dict]:
  """Label one scene; returns (shard arrays, shard metadata) as ``dggn_jax.data.schema`` says.

  ``processes`` overrides ``job.processes`` for the C MuJoCo backend (the labels do not depend on
  it; ``label_scenes`` passes 1 when it already runs one scene per worker process).
  """
  scene_id, asset, pose = scene
  sseed = shard_seed(seed, scene_id)
  rng = np.random.default_rng(sseed)
  tm = build_trial_model(asset, pose, gripper, settings)
  seeds = antipodal_seeds(tm, asset, job.num_seeds, rng)
  draws = job.per_seed * (job.oversample if job.balanced else 1)
  actions, seed_index = perturb(seeds, draws, rng, pos_std=job.pos_std, rot_std=job.rot_std) if len(seeds) else (np.zeros((0, 6)), np.zeros(0, np.int32))
  actions = actions.astype(np.float32)
  if not len(actions):
    res = {"success": np.zeros(0, bool), "valid": np.zeros(0, bool), "in_collision": np.zeros(0, bool)}
  elif job.backend == "mujoco":
    res = run_reference(tm, actions, processes=processes or job.processes or None)
  else:
    res = BatchLabeller(make_mjx_trial(tm), job.batch_size, devices)(actions)
  dropped = np.zeros(0, np.int64)
  if job.balanced and len(actions):
    keep, dropped = balanced_selection(res["success"], res["valid"], seed_index, job.per_seed, rng)
    actions, seed_index = actions[keep], seed_index[keep]
    res = {k: np.asarray(v)[keep] for k, v in res.items()}
  n = len(actions)
  arrays = {
      "scene_id": np.full(n, str(scene_id)), "seed_index": seed_index.astype(np.int32),
      "action": actions.astype(np.float32), "label": np.asarray(res["success"], np.uint8),
      "valid": np.asarray(res["valid"], bool), "in_collision": np.asarray(res["in_collision"], bool),
      "seeds": seeds.astype(np.float32).reshape(-1, 6)}
  meta = {
      "schema_version": SCHEMA_VERSION, "scene_id": str(scene_id), "object": asset.metadata(),
      "scene_pose": _pose_dict(pose), "settled_pose": _pose_dict(tm.settled_pose),
      "settings": settings.to_dict(), "gripper": gripper.to_dict(), "job": job.to_dict(),
      "seed": int(seed), "shard_seed": sseed, "dropped_seeds": [int(s) for s in dropped],
      "counts": {"grasps": n, "successes": int(arrays["label"].sum()),
                 "invalid": int((~arrays["valid"]).sum()),
                 "in_collision": int(arrays["in_collision"].sum()), "seeds_found": len(seeds),
                 "seeds_wanted": job.num_seeds}}
  return arrays, meta


def _same_config(meta: dict, settings: TrialSettings, gripper: GripperSpec, job: LabelJob,
                 seed: int) -> bool:
  return (meta.get("settings") == settings.to_dict() and meta.get("gripper") == gripper.to_dict()
          and meta.get("job") == job.to_dict() and meta.get("seed") == int(seed))


def label_scenes(scenes: Sequence[Scene], out_dir, settings: TrialSettings = LABEL_SETTINGS,
                 seed: int = 0, *, job: LabelJob = LabelJob(), gripper: GripperSpec = GripperSpec(),
                 devices=None, progress: bool = True) -> list[Path]:
  """Label every scene into ``out_dir/shard_<scene_id>.npz``; returns all shard paths in order.

  A shard that exists with the same settings, gripper, job and seed is skipped (resume); one that
  exists with different ones raises ValueError (delete it or pick another ``out_dir``); an
  unreadable one is relabelled.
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
  for path, (arrays, meta) in _labelled(todo, settings, seed, job, gripper, devices):
    write_shard(path, arrays, meta)
    done += draws
    succ += meta["counts"]["successes"]
    kept += meta["counts"]["grasps"]
    rate = done / max(time.perf_counter() - start, 1e-9)
    bar.update(draws)
    bar.set_postfix(grasps_per_s=f"{rate:.0f}", success=f"{succ / max(kept, 1):.3f}")
  bar.close()
  return paths


def _label_one(args):
  scene, path, settings, seed, job, gripper = args
  return path, label_scene(scene, settings, seed, job, gripper, processes=1)


def _labelled(todo, settings, seed, job, gripper, devices):
  """(path, (arrays, meta)) of every scene to do, as each finishes.

  MJX labels scene after scene (each batch fills the devices). C MuJoCo with several processes
  labels whole scenes in parallel, one per worker of one pool that lives for the whole job (a pool
  per scene would pay the workers' start-up, about a second each, for every scene; and a scene's
  seed sampling and settling are serial work that this spreads over the cores too). Each shard's
  labels depend on its own seed alone, so the order of completion does not change them.
  """
  import multiprocessing as mp
  import os
  procs = job.processes or os.cpu_count() or 1
  if job.backend != "mujoco" or procs == 1 or len(todo) < 2:
    for scene, path in todo:
      yield path, label_scene(scene, settings, seed, job, gripper, devices)
    return
  ctx = mp.get_context("spawn")  # no fork of a process that has started JAX's threads
  with ctx.Pool(min(procs, len(todo))) as pool:
    yield from pool.imap_unordered(_label_one, [(sc, p, settings, seed, job, gripper) for sc, p in todo])
