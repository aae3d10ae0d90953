"""What a work directory ``W`` holds, and the one place each of its names is spelled.

    W/objects/                    the object set (unless the recipe's ``[objects] path`` names another)
    W/scenes.json                 the static scenes, their splits and the object set they came from
    W/renders/<scene>.npz         32 views of RGBD + silhouette per scene, and its voxel grid
    W/labels/shard_<scene>.npz    simulated grasps of a train or val scene
    W/labels_eval/...             the test scenes' balanced evaluation sets, in shards of the same form
    W/train/<model>-<stage>/      one training run: checkpoints/ (with their config.json), metrics.jsonl;
                                  training seed K > 0 of an outcome network: <model>-<stage>-seedK/
    W/results/                    evaluation.json, planning.json, planning_trajectories.npz
    W/report/                     report.md, its figures and headline.json
    W/xla_cache/                  the compile cache
    W/recipe.json                 the recipe the folder was made with
    W/stages.json                 each pipeline stage's wall time
    W/.dggn.lock                  held by the pipeline process at work here (``dggn_jax.workdir_lock``)

Every reader and writer of a workdir asks here for its paths; tests spell the names out themselves.
"""

from __future__ import annotations

from pathlib import Path

from dggn_jax.data.schema import shard_name

OBJECTS = "objects"
SCENES = "scenes.json"
RENDERS = "renders"
LABELS = "labels"
LABELS_EVAL = "labels_eval"
TRAIN = "train"
RESULTS = "results"
REPORT = "report"
XLA_CACHE = "xla_cache"
RECIPE = "recipe.json"
STAGES = "stages.json"
LOCK = ".dggn.lock"  # hidden, and not in DATA_ENTRIES: a variant copying a workdir takes no lock with it
CHECKPOINTS = "checkpoints"  # inside a training run's folder
BEST = "best"  # inside a training run's folder: the parameters of its best validation pass

# What a variant of a finished workdir (another model option, another training seed) can copy
# instead of remaking: its data, its recipe and its compile cache; training runs it shares are named
# by the caller (e.g. ``run_entry("dggn", "shape")``).
DATA_ENTRIES = (OBJECTS, RENDERS, LABELS, LABELS_EVAL, SCENES, RECIPE, XLA_CACHE)
# Everything a run writes at the top level.
ENTRIES = frozenset({*DATA_ENTRIES, TRAIN, RESULTS, REPORT, STAGES, LOCK})


def objects_dir(workdir) -> Path:
  return Path(workdir) / OBJECTS


def scenes_file(workdir) -> Path:
  return Path(workdir) / SCENES


def renders_dir(workdir) -> Path:
  return Path(workdir) / RENDERS


def render_file(workdir, scene_id: str) -> Path:
  return renders_dir(workdir) / f"{scene_id}.npz"


def labels_dir(workdir, balanced: bool = False) -> Path:
  """``W/labels`` (training grasps) or, ``balanced``, ``W/labels_eval`` (the evaluation sets)."""
  return Path(workdir) / (LABELS_EVAL if balanced else LABELS)


def shard_file(workdir, scene_id: str, balanced: bool = False) -> Path:
  return labels_dir(workdir, balanced) / shard_name(scene_id)


def run_entry(model: str, stage: str, seed: int = 0) -> str:
  """A training run's folder relative to the workdir: ``train/<model>-<stage>``, and for training
  seed ``seed`` > 0 ``train/<model>-<stage>-seed<seed>`` (seed 0 keeps the single-seed name)."""
  return f"{TRAIN}/{model}-{stage}" + (f"-seed{seed}" if seed else "")


def run_dir(workdir, model: str, stage: str, seed: int = 0) -> Path:
  return Path(workdir) / run_entry(model, stage, seed)


def checkpoints_dir(run) -> Path:
  """A training run's checkpoints (and their config.json), given the run's folder."""
  return Path(run) / CHECKPOINTS


def best_dir(run) -> Path:
  """A training run's best-validation parameters (``keep_best``), given the run's folder."""
  return Path(run) / BEST


def results_dir(workdir) -> Path:
  return Path(workdir) / RESULTS


def evaluation_file(workdir) -> Path:
  return results_dir(workdir) / "evaluation.json"


def planning_file(workdir) -> Path:
  return results_dir(workdir) / "planning.json"


def trajectories_file(workdir) -> Path:
  return results_dir(workdir) / "planning_trajectories.npz"


def report_dir(workdir) -> Path:
  return Path(workdir) / REPORT


def report_file(workdir) -> Path:
  return report_dir(workdir) / "report.md"


def headline_file(workdir) -> Path:
  """The run's headline figures, machine-readable (``dggn_jax.headline``)."""
  return report_dir(workdir) / "headline.json"


def cache_dir(workdir) -> Path:
  return Path(workdir) / XLA_CACHE


def recipe_file(workdir) -> Path:
  return Path(workdir) / RECIPE


def stages_file(workdir) -> Path:
  return Path(workdir) / STAGES


def lock_file(workdir) -> Path:
  return Path(workdir) / LOCK
