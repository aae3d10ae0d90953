"""``dggn label``: label perturbed grasps of scenes into shards (the work is ``label_scenes``).

Input, one of:
  --workdir W --objects DIR   the scenes of ``W/scenes.json`` (written by ``dggn render``) with their
                  objects from the set DIR; shards go to ``W/labels/`` (``W/labels_eval/`` with
                  ``--balanced``) unless ``--out`` says otherwise
  --objects DIR   an object set (``dggn objects generate``) or a directory of ObjectAsset ``*.npz``;
                  each object rests at the origin, scene_id = object name / file stem
  --scenes FILE   JSON list of {"scene_id", "object_file" (.npz, relative to FILE), "pos", "quat"}
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

from dggn_jax import layout
from dggn_jax.io import read_json
from dggn_jax.sim.settings import BACKENDS


def _workdir_scenes(workdir: Path, objects_dir, splits=None):
  """(scene_id, asset, pose) of the scenes in ``W/scenes.json`` (of ``splits``, default all)."""
  from dggn_jax.objects.sets import ObjectSet
  from dggn_jax.scenes import load_scenes
  if not objects_dir:
    raise ValueError("--workdir needs --objects DIR, the object set its scenes were made from")
  objset = ObjectSet.load(objects_dir)
  path = layout.scenes_file(workdir)
  scenes = load_scenes(path)
  if splits:
    scenes = [s for s in scenes if s.split in splits]
    if not scenes:
      raise ValueError(f"{path} has no scenes of split(s) {', '.join(splits)}")
  missing = sorted({s.object_name for s in scenes} - set(objset.names()))
  if missing:
    raise ValueError(f"{objects_dir} lacks objects of {path}: {missing[:5]}")
  return [(s.scene_id, objset.asset(s.object_name), s.pose) for s in scenes]


def parse_shard(text: str | None) -> tuple[int, int] | None:
  """'I/N' -> (I, N) with 0 <= I < N: this worker labels every N-th scene starting at I."""
  if text is None:
    return None
  try:
    i, n = (int(x) for x in text.split("/"))
  except ValueError:
    raise ValueError(f"--shard must look like I/N (e.g. 0/4), got {text!r}") from None
  if not (n >= 1 and 0 <= i < n):
    raise ValueError(f"--shard I/N needs 0 <= I < N, got {text!r}")
  return i, n


def select_shard(scenes: list, shard: tuple[int, int] | None) -> list:
  """The scenes of worker I of N (every N-th from I); all of them when ``shard`` is None.

  Shard seeds depend on the scene id only, so any split gives the same labels as one worker."""
  return list(scenes) if shard is None else list(scenes)[shard[0]::shard[1]]


def _scenes(args):
  from dggn_jax.objects.asset import ObjectAsset
  from dggn_jax.scene import ObjectPose
  if args.workdir:
    if args.scenes:
      raise ValueError("give --workdir (with --objects) or --scenes, not both")
    return _workdir_scenes(args.workdir, args.objects, args.splits)
  if bool(args.objects) == bool(args.scenes):
    raise ValueError("give exactly one of --objects DIR or --scenes FILE")
  origin = ObjectPose((0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0))
  if args.objects and (Path(args.objects) / "manifest.json").exists():
    from dggn_jax.objects.sets import ObjectSet
    objset = ObjectSet.load(args.objects)
    return [(name, objset.asset(name), origin) for name in objset.names()]
  if args.objects:
    files = sorted(Path(args.objects).glob("*.npz"))
    if not files:
      raise FileNotFoundError(f"no *.npz objects in {args.objects}")
    return [(f.stem, ObjectAsset.load(f), origin) for f in files]
  path = Path(args.scenes)
  entries = read_json(path)
  if not isinstance(entries, list):
    raise ValueError(f"{path} must hold a JSON list of scenes")
  scenes = []
  for i, e in enumerate(entries):
    try:
      pose = ObjectPose(tuple(map(float, e["pos"])), tuple(map(float, e["quat"])))
      scenes.append((str(e["scene_id"]), ObjectAsset.load(path.parent / e["object_file"]), pose))
    except (KeyError, TypeError) as err:
      raise ValueError(f"{path} entry {i} needs scene_id, object_file, pos, quat: {err}") from err
  return scenes


def parse_gripper(items):
  """GripperSpec from "KEY=VALUE" strings (values in TOML syntax), over the standard hand."""
  from dggn_jax import configs
  from dggn_jax.sim.gripper import GripperSpec
  d = {}
  for item in items:
    key, sep, value = item.partition("=")
    if not sep or not key.strip():
      raise ValueError(f"--gripper needs KEY=VALUE (e.g. max_opening=0.1), got {item!r}")
    d[key.strip()] = configs.toml_value(value)
  return configs.from_dict(GripperSpec, d, "--gripper")


def run(args) -> int:
  if args.backend == "warp":
    from dggn_jax.sim.warp import leave_gpu_memory_to_warp
    leave_gpu_memory_to_warp()
  from dggn_jax.sim.label import LabelJob, label_scenes
  from dggn_jax.sim.settings import LABEL_SETTINGS, REFERENCE_SETTINGS
  settings = {"label": LABEL_SETTINGS, "reference": REFERENCE_SETTINGS}[args.settings]
  if args.piece_bins:
    settings = settings.replace(piece_bins=tuple(args.piece_bins))
  job = LabelJob(num_seeds=args.num_seeds, per_seed=args.per_seed, balanced=args.balanced,
                 oversample=args.oversample, oversample_round=min(args.oversample_round, args.oversample),
                 batch_size=args.batch_size, backend=args.backend,
                 pos_std=args.pos_std, rot_std=math.radians(args.rot_std_deg),
                 processes=args.processes, verify_seeds=not args.no_verify_seeds)
  out = args.out or (layout.labels_dir(args.workdir, args.balanced) if args.workdir else None)
  if out is None:
    raise ValueError("give --out DIR (or --workdir W, which writes to W/labels)")
  gripper = parse_gripper(args.gripper or ())
  scenes = select_shard(_scenes(args), parse_shard(args.shard))
  paths = label_scenes(scenes, out, settings, args.seed, job=job, gripper=gripper, progress=not args.quiet)
  print(f"{len(paths)} shards in {out}")
  return 0


def register(subparsers) -> None:
  p = subparsers.add_parser("label", help="label perturbed grasps of scenes in batched MJX",
                            description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
  p.add_argument("--workdir", type=Path, help="workdir whose scenes.json to label (see above)")
  p.add_argument("--objects", help="object set (or directory of ObjectAsset .npz files)")
  p.add_argument("--splits", nargs="+", choices=("train", "val", "test"),
                 help="--workdir: label only the scenes of these splits (default all)")
  p.add_argument("--scenes", help="scenes JSON list")
  p.add_argument("--out", type=Path, help="output directory of shard_<scene_id>.npz files")
  p.add_argument("--seed", type=int, default=0,
                 help="global seed; each scene's shard draws from (seed, crc32(scene id)), so a shard "
                 "labels the same whichever worker or run takes it")
  p.add_argument("--shard", metavar="I/N", help="label only scenes I, I+N, I+2N, ... (one of N "
                 "workers or hosts; all write into the same output directory)")
  p.add_argument("--num-seeds", type=int, default=10, help="seed grasps per scene")
  p.add_argument("--per-seed", type=int, default=100, help="perturbations per seed (paper: 100)")
  p.add_argument("--balanced", action="store_true", help="balanced evaluation sets (50%% success)")
  p.add_argument("--pos-std", type=float, default=0.05,
                 help="position perturbation std in metres (paper appendix: 0.05)")
  p.add_argument("--rot-std-deg", type=float, default=20.0,
                 help="orientation perturbation std in Euler degrees (paper appendix: 20)")
  p.add_argument("--oversample", type=int, default=10,
                 help="balanced: at most this many draws per kept grasp")
  p.add_argument("--oversample-round", type=int, default=2,
                 help="balanced: draws per kept grasp per round; seeds still short get another round")
  p.add_argument("--piece-bins", type=int, nargs="+", metavar="N",
                 help="MJX: pad every object with inert pieces to the next of these piece counts, so "
                 "objects share compiled trials (the paper recipe: 13 19 25 33)")
  p.add_argument("--batch-size", type=int, default=1024,
                 help="grasps simulated at once (MJX / Warp); larger fills a GPU better")
  p.add_argument("--settings", choices=("label", "reference"), default="label",
                 help="label: the tuned preset (10 solver iterations, no palm contacts in the dynamics, "
                 "early exit; agreement with reference measured in sim/settings.py); reference: "
                 "MuJoCo's default solver settings at a 2 ms step")
  p.add_argument("--backend", choices=BACKENDS, default="mjx",
                 help="mjx: batched MJX-JAX on the accelerator; mujoco: the same trial in C MuJoCo on "
                 "CPU processes (faster on a CPU-only machine); warp: MJX's Warp implementation "
                 "(NVIDIA GPUs; needs pip install 'dggn_jax[warp]'), up to 16 objects per compiled model")
  p.add_argument("--processes", type=int, default=0,
                 help="CPU processes (0 = all cores): the trials with --backend mujoco, the seed "
                 "sampling with --backend mjx or warp")
  p.add_argument("--gripper", nargs="+", metavar="KEY=VALUE",
                 help="the hand, over the standard 8 cm Franka-like one: GripperSpec fields, e.g. "
                 "--gripper max_opening=0.1 finger_force=60 (recorded in every shard; a recipe's "
                 "[gripper] section does the same for dggn reproduce)")
  p.add_argument("--no-verify-seeds", action="store_true",
                 help="keep antipodal seeds without running them first (by default a seed is kept only if its "
                 "unperturbed grasp succeeds in the C MuJoCo trial, as a human demonstration does)")
  p.add_argument("--quiet", action="store_true", help="no progress bar")
  p.set_defaults(func=run)
