"""Recipes: one TOML file names every stage's settings, from the objects to the report.

    seeds        training seeds of the outcome networks (each table cell: mean and spread over them)
    [perturbation]  pos_std (m), rot_std (rad): the one law that perturbs the seed grasps of the
                 training, validation and test sets (mixed = true lets [label] / [eval_label] job
                 tables set their own, on purpose)
    [objects]    set = "quickstart" | "vr101" (a standard set), seed; or path = an existing set dir
    [render]     scenes_per_object, image_size, seed, workers (0 = all cores), backend
    [label]      seed, settings ("label" | "reference"), piece_bins, trial (TrialSettings fields over
                 the preset, e.g. trial = { max_geom_pairs = 4 }) and job (LabelJob fields)
    [eval_label] the same for the balanced sets of the val and test splits (balanced = true): the
                 validation set that selects the networks is built exactly like the test set
    [gripper]    GripperSpec fields (the hand: opening, fingers, force, friction), one hand for
                 labelling, planning and the pre-grasp image the model sees; default a Franka-like
                 8 cm hand
    [model]      ModelConfig fields (one config builds DGGN and the baseline)
    [shape] [outcome] [baseline]   TrainConfig fields of the three training runs
    [evaluate]   elevations, azimuths (views per elevation), batch, shape_views, oracle (also train
                 and evaluate DGGN on the true voxels: the ceiling row of Tables I-II)
    [plan]       planners, repeats, max_steps, elevation, max_seeds_per_scene, ..., backend (the
                 simulator that executes the planners' poses; default [eval_label]'s)

Built-in recipes live in the package (``dggn_jax/recipes/*.toml``: ``quickstart``,
``vr_grasping_101``); ``load_recipe`` takes such a name or a path. Every section is validated by
the dataclass it configures, so a typo fails at load time with the known keys listed.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import tomllib
from pathlib import Path

from dggn_jax import configs
from dggn_jax.models import ModelConfig
from dggn_jax.sim.gripper import GripperSpec
from dggn_jax.train.config import TrainConfig

RECIPE_DIR = Path(__file__).parent / "recipes"


@dataclasses.dataclass(frozen=True)
class ObjectsSection:
  set: str = "quickstart"  # a standard set name (dggn_jax.objects.sets.STANDARD_SETS)
  seed: int | None = None  # None: the standard set's own seed
  path: str | None = None  # an existing object set directory instead (e.g. with imported meshes)


@dataclasses.dataclass(frozen=True)
class PerturbationSection:
  """The seed-perturbation law of every split (paper appendix: 5 cm and 20 degrees per axis)."""
  pos_std: float = 0.05  # metres, per axis
  rot_std: float = 0.3490658503988659  # radians (20 degrees), per Euler angle
  mixed: bool = False  # True: [label] / [eval_label] job tables may set other laws (on purpose)

  def __post_init__(self):
    for name in ("pos_std", "rot_std"):
      v = getattr(self, name)
      if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
        raise ValueError(f"[perturbation] {name} must be a finite number >= 0, got {v!r}")


@dataclasses.dataclass(frozen=True)
class RenderSection:
  scenes_per_object: int = 2
  image_size: int = 128
  seed: int = 0
  workers: int = 0  # 0 = all CPU cores
  backend: str = "mujoco"


@dataclasses.dataclass(frozen=True)
class LabelSection:
  seed: int = 0
  settings: str = "label"  # "label" (the fast preset) or "reference"
  job: dict = dataclasses.field(default_factory=dict)  # LabelJob fields
  piece_bins: tuple[int, ...] = ()  # TrialSettings.piece_bins: MJX compile sharing across objects
  trial: dict = dataclasses.field(default_factory=dict)  # other TrialSettings fields over the preset


@dataclasses.dataclass(frozen=True)
class EvaluateSection:
  elevations: tuple[float, ...] = (15.0, 30.0, 45.0, 60.0)
  azimuths: int = 8  # views per elevation that classify each grasp (the rig has 8)
  batch: int = 256
  shape_views: int = 4  # views per scene reconstructed for the IoU table
  oracle: bool = True  # DGGN on the true voxels too (trained and evaluated): the geometry ceiling


@dataclasses.dataclass(frozen=True)
class PlanSection:
  planners: tuple[str, ...] = ("random_directions", "cem")
  repeats: int = 8  # searches per test seed (paper: 8), each from another view and failed start
  max_steps: int = 20  # executed poses per search (paper: 20)
  elevation: float = 15.0  # the views the searches see
  max_seeds_per_scene: int = 0  # 0 = every seed of the balanced evaluation sets
  num_directions: int = 10  # random_directions: candidates per step (paper: 10)
  cem_population: int = 64
  cem_elites: int = 8
  seed: int = 0
  # The simulator that executes the planners' poses: "" = [eval_label]'s backend (the trial that
  # labelled the evaluation sets), or "mujoco" / "mjx" / "warp"; it runs with [eval_label]'s
  # batch_size and processes. Planning simulates a few hundred poses per step, one step at a time,
  # where C MuJoCo on the CPU cores can beat a GPU backend's fixed-length phases (docs/performance.md).
  backend: str = ""


@dataclasses.dataclass(frozen=True)
class Recipe:
  name: str
  objects: ObjectsSection
  render: RenderSection
  label: LabelSection
  eval_label: LabelSection
  gripper: GripperSpec
  model: ModelConfig
  shape: TrainConfig
  outcome: TrainConfig
  baseline: TrainConfig
  evaluate: EvaluateSection
  plan: PlanSection
  perturbation: PerturbationSection = PerturbationSection()
  seeds: int = 1  # training seeds of the outcome networks
  source: str = ""  # where it was loaded from

  def section_hash(self, name: str) -> str:
    """A short hash of one section (what a finished stage's marker must match)."""
    x = getattr(self, name)
    # ModelConfig.to_dict leaves out later fields at their default: older workdirs' caches still match;
    # so does _ADDED_LATER for the other sections.
    d = x.to_dict() if isinstance(x, ModelConfig) else _asdict(x)
    later = _ADDED_LATER.get(name, {})
    d = {k: v for k, v in d.items() if not (k in later and v == later[k])}
    blob = json.dumps(d, sort_keys=True, default=str)
    return hashlib.sha256(blob.encode()).hexdigest()[:16]

  def to_dict(self) -> dict:
    return {f.name: _asdict(getattr(self, f.name)) for f in dataclasses.fields(self)}

  def training(self, model: str, stage: str, seed: int = 0) -> TrainConfig:
    """The section that trains ``model``'s ``stage``: [shape], [outcome] (DGGN and the oracle,
    which takes the true voxels) or [baseline]; training seed ``seed`` (0 .. seeds - 1) draws its
    initialisation and batches from the section's seed + ``seed``."""
    cfg = getattr(self, TRAIN_SECTIONS[model, stage])
    if model == "oracle":
      cfg = dataclasses.replace(cfg, true_geometry=True)
    return dataclasses.replace(cfg, seed=cfg.seed + seed) if seed else cfg

  def outcome_models(self) -> tuple[str, ...]:
    """The outcome networks the recipe trains and evaluates."""
    return ("baseline", "dggn") + (("oracle",) if self.evaluate.oracle else ())

  def label_job(self, which: str = "label"):
    from dggn_jax.sim.label import LabelJob
    section = getattr(self, which)
    job = dict(section.job)
    law = self.perturbation
    for key in ("pos_std", "rot_std"):
      if key in job and not law.mixed and not math.isclose(float(job[key]), getattr(law, key), rel_tol=1e-6):
        raise ValueError(f"[{which}] job sets {key} = {job[key]} but [perturbation] {key} is {getattr(law, key)}: "
                         "training, validation and test grasps are drawn from one law. Set it once in "
                         "[perturbation] (and remove it from the job table), or set [perturbation] mixed = true "
                         "to draw the splits from different laws on purpose")
      job.setdefault(key, getattr(law, key))
    if which == "eval_label":
      job["balanced"] = True
    return configs.from_dict(LabelJob, job, f"[{which}] LabelJob")

  def perturbation_laws(self) -> dict[str, list[float]]:
    """{"train": [pos_std m, rot_std rad], "validation": [...], "test": [...]} as labelled."""
    train, held_out = self.label_job("label"), self.label_job("eval_label")
    return {"train": [train.pos_std, train.rot_std], "validation": [held_out.pos_std, held_out.rot_std],
            "test": [held_out.pos_std, held_out.rot_std]}

  def trial_settings(self, which: str = "label"):
    from dggn_jax.sim.settings import LABEL_SETTINGS, REFERENCE_SETTINGS
    name = getattr(self, which).settings
    presets = {"label": LABEL_SETTINGS, "reference": REFERENCE_SETTINGS}
    if name not in presets:
      raise ValueError(f"[{which}] settings must be 'label' or 'reference', got {name!r}")
    section = getattr(self, which)
    changes = dict(section.trial)
    if "piece_bins" in changes:
      raise ValueError(f"[{which}] sets piece_bins itself, not in its trial table")
    if section.piece_bins:
      changes["piece_bins"] = tuple(section.piece_bins)
    return configs.from_dict(type(presets[name]), {**presets[name].to_dict(), **changes},
                             f"[{which}] trial settings")


def _asdict(x):
  return dataclasses.asdict(x) if dataclasses.is_dataclass(x) else x


# Section fields added after workdirs were first written, with their default: left out of the
# section's hash while at it, so finished stages of older workdirs stay cached.
_ADDED_LATER = {"plan": {"backend": ""}, "evaluate": {"oracle": True}}

_SECTIONS = {"perturbation": PerturbationSection, "objects": ObjectsSection, "render": RenderSection,
             "label": LabelSection,
             "eval_label": LabelSection, "gripper": GripperSpec, "evaluate": EvaluateSection,
             "plan": PlanSection}
_TRAIN_STAGES = {"shape": "shape", "outcome": "outcome", "baseline": "outcome"}
TRAIN_SECTIONS = {("dggn", "shape"): "shape", ("dggn", "outcome"): "outcome", ("baseline", "outcome"): "baseline",
                  ("oracle", "outcome"): "outcome"}


def builtin_recipes() -> list[str]:
  return sorted(p.stem for p in RECIPE_DIR.glob("*.toml"))


def resolve(recipe: str | Path) -> Path:
  """A recipe path, or the file of a built-in recipe name."""
  p = Path(recipe)
  if p.exists():
    return p
  if p.suffix == "" and (RECIPE_DIR / f"{p.name}.toml").exists():
    return RECIPE_DIR / f"{p.name}.toml"
  raise FileNotFoundError(f"no recipe {recipe!r}: give a TOML path or one of {', '.join(builtin_recipes())}")


def load_recipe(recipe: str | Path, overrides=()) -> Recipe:
  """The recipe of a path or built-in name, with ``overrides`` ("section.key=value", value in TOML
  syntax, e.g. ``model.projector_impl="pallas"``, ``shape.steps=100``, ``label.job.backend="mujoco"``)."""
  path = resolve(recipe)
  try:
    raw = tomllib.loads(path.read_text())
  except tomllib.TOMLDecodeError as e:
    raise ValueError(f"{path} is not valid TOML: {e}") from e
  for o in overrides:
    apply_override(raw, o)
  return recipe_from_dict(raw, str(path))


def stored_recipe(path: str | Path) -> Recipe:
  """The recipe a pipeline stored in a workdir (``W/recipe.json``, ``Recipe.to_dict`` as JSON)."""
  from dggn_jax.io import read_json
  return recipe_from_dict(_file_form(read_json(path)), str(path))


def _file_form(d: dict) -> dict:
  """``Recipe.to_dict`` less what a recipe file does not hold: its source and [model]'s copy of [gripper]."""
  d.pop("source", None)
  d.get("model", {}).pop("gripper", None)
  return d


def changes_from_source(recipe: Recipe) -> dict[str, tuple] | None:
  """{"section.key": (value in the recipe file, value in ``recipe``)} for every setting that
  differs (what ``--set`` changed); None when the source file is gone or no longer loads."""
  try:
    base = load_recipe(recipe.source)
  except (OSError, ValueError):
    return None
  out = {}

  def walk(a, b, key):
    if isinstance(a, dict) and isinstance(b, dict):
      for k in sorted(set(a) | set(b)):
        walk(a.get(k), b.get(k), f"{key}.{k}" if key else k)
    elif a != b:
      out[key] = (a, b)

  walk(_file_form(base.to_dict()), _file_form(recipe.to_dict()), "")
  return out


def apply_override(raw: dict, text: str) -> None:
  """Set one "a.b.c=value" in the raw recipe dict (value parsed as TOML; bare words as strings)."""
  key, sep, value = text.partition("=")
  parts = [k.strip() for k in key.split(".")]
  if sep and parts in (["seeds"], ["name"]):  # the recipe's top-level keys
    raw[parts[0]] = configs.toml_value(value)
    return
  if not sep or len(parts) < 2 or not all(parts):
    raise ValueError(f"--set needs SECTION.KEY=VALUE (e.g. shape.steps=100), got {text!r}")
  v = configs.toml_value(value)
  node = raw
  for k in parts[:-1]:
    node = node.setdefault(k, {})
    if not isinstance(node, dict):
      raise ValueError(f"--set {text!r}: {k} is not a section")
  node[parts[-1]] = v


def recipe_from_dict(raw: dict, source: str = "") -> Recipe:
  known = {"name", "seeds", *_SECTIONS, "model", *_TRAIN_STAGES}
  unknown = set(raw) - known
  if unknown:
    raise ValueError(f"{source or 'recipe'}: unknown sections {sorted(unknown)}; known: {sorted(known)}")
  for k, v in raw.items():
    if k not in ("name", "seeds") and not isinstance(v, dict):
      raise ValueError(f"{source or 'recipe'}: [{k}] must be a table of settings")
  seeds = raw.get("seeds", 1)
  if isinstance(seeds, bool) or not isinstance(seeds, int) or seeds < 1:
    raise ValueError(f"{source or 'recipe'}: seeds (the outcome networks' training seeds) must be an integer "
                     f">= 1, got {seeds!r}")
  out = {"name": str(raw.get("name", Path(source).stem or "recipe")), "source": source, "seeds": seeds}
  for k, cls in _SECTIONS.items():
    out[k] = configs.from_dict(cls, raw.get(k, {}), f"[{k}]")
  if "gripper" in raw.get("model", {}):
    raise ValueError(f"{source or 'recipe'}: set the hand in the [gripper] section, not [model] gripper "
                     "(one hand labels, plans and is drawn into the model's images)")
  model = {**raw.get("model", {}), "gripper": out["gripper"].to_dict()}
  out["model"] = configs.from_dict(ModelConfig, model, "[model]")
  for k, stage in _TRAIN_STAGES.items():
    d = dict(raw.get(k, {}))
    if d.setdefault("stage", stage) != stage:
      raise ValueError(f"[{k}] trains stage {stage!r}; remove its stage = {d['stage']!r}")
    out[k] = configs.from_dict(TrainConfig, d, f"[{k}]")
  recipe = Recipe(**out)
  recipe.label_job("label"), recipe.label_job("eval_label")  # validate now, not hours later
  recipe.trial_settings("label"), recipe.trial_settings("eval_label")
  if recipe.model.image_size != recipe.render.image_size:
    raise ValueError(f"[model] image_size {recipe.model.image_size} must equal [render] image_size "
                     f"{recipe.render.image_size}")
  unknown_planners = set(recipe.plan.planners) - {"random_directions", "cem"}
  if unknown_planners:
    raise ValueError(f"[plan] planners must be random_directions and/or cem, got {sorted(unknown_planners)}")
  _check_sections(recipe)
  return recipe


def _check_sections(recipe: Recipe) -> None:
  """Refuse values of [objects], [render], [evaluate] and [plan] that their stage would refuse
  (or quietly clip) only after the data and training stages before it have run."""
  from dggn_jax.objects.sets import STANDARD_SETS
  from dggn_jax.plan_eval import make_planner
  from dggn_jax.render_cli import BACKENDS as RENDER_BACKENDS
  from dggn_jax.rig import DEFAULT_RIG

  def at_least(section: str, name: str, low: int, why: str = "") -> None:
    v = getattr(getattr(recipe, section), name)
    if v < low:
      raise ValueError(f"[{section}] {name} must be >= {low}{why}, got {v}")

  def rig_elevation(section: str, name: str, value) -> None:
    if not any(abs(float(value) - e) < 1e-6 for e in DEFAULT_RIG.elevations_deg):
      raise ValueError(f"[{section}] {name}: {value} is not an elevation of the camera rig; the renders have "
                       f"views at {', '.join(f'{e:g}' for e in DEFAULT_RIG.elevations_deg)} degrees")

  o = recipe.objects
  if o.path is None and o.set not in STANDARD_SETS:
    raise ValueError(f"[objects] set {o.set!r} is not a standard set ({', '.join(STANDARD_SETS)}); "
                     "for a set of your own give its directory as [objects] path")
  if o.seed is not None:
    at_least("objects", "seed", 0)
  for name, low, why in (("scenes_per_object", 1, ""), ("seed", 0, ""), ("workers", 0, " (0 = all cores)"),
                         ("image_size", 1, "")):
    at_least("render", name, low, why)
  if recipe.render.backend not in RENDER_BACKENDS:
    raise ValueError(f"[render] backend must be {' or '.join(map(repr, RENDER_BACKENDS))}, "
                     f"got {recipe.render.backend!r}")
  if not recipe.evaluate.elevations:
    raise ValueError("[evaluate] elevations is empty; give the rig elevations to tabulate, e.g. [15, 30, 45, 60]")
  for e in recipe.evaluate.elevations:
    rig_elevation("evaluate", "elevations", e)
  at_least("evaluate", "azimuths", 1)
  if recipe.evaluate.azimuths > len(DEFAULT_RIG.azimuths_deg):
    raise ValueError(f"[evaluate] azimuths must be <= {len(DEFAULT_RIG.azimuths_deg)} (the rig's azimuths per "
                     f"elevation), got {recipe.evaluate.azimuths}")
  at_least("evaluate", "batch", 1)
  at_least("evaluate", "shape_views", 1)
  if not recipe.plan.planners:
    raise ValueError("[plan] planners is empty; give random_directions and/or cem")
  for name, low, why in (("repeats", 1, ""), ("max_steps", 1, ""), ("seed", 0, ""),
                         ("max_seeds_per_scene", 0, " (0 = every seed)")):
    at_least("plan", name, low, why)
  rig_elevation("plan", "elevation", recipe.plan.elevation)
  from dggn_jax.sim.settings import BACKENDS
  if recipe.plan.backend not in ("",) + tuple(BACKENDS):
    raise ValueError(f"[plan] backend must be \"\" ([eval_label]'s) or one of {tuple(BACKENDS)}, "
                     f"got {recipe.plan.backend!r}")
  for name in recipe.plan.planners:
    try:
      make_planner(name, recipe.plan)
    except ValueError as e:
      raise ValueError(f"[plan] {name}: {e}") from None
