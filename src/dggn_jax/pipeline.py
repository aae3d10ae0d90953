"""The whole paper as one resumable pipeline over a workdir: ``run(recipe, workdir, stages)``.

Stages, in order (each also runs alone: ``dggn reproduce --stages NAME``):

==============  ==============================================================================
objects         the object set (a standard set generated into ``W/objects``, or ``[objects] path``)
render          ``W/scenes.json`` + ``W/renders/<scene>.npz`` (32 views RGBD, GT voxels)
label           ``W/labels/``: perturbed, simulated grasps of the train scenes
eval_label      ``W/labels_eval/``: the val and test scenes' balanced sets (validation and test)
train_shape     ``W/train/dggn-shape``: stage 1, the shape network
train_dggn      ``W/train/dggn-outcome[-seedK]``: stage 2, DGGN's outcome network (shape network
                fixed), one run per training seed
train_baseline  ``W/train/baseline-outcome[-seedK]``: the baseline CNN, per seed
train_oracle    ``W/train/oracle-outcome[-seedK]``: DGGN's outcome network on the true voxels, per
                seed (``[evaluate] oracle``)
evaluate        ``W/results/evaluation.json``: Tables I-II (accuracy by category x elevation), IoU
plan            ``W/results/planning.json``: Table III (planning success in simulation)
report          ``W/report/report.md`` and its figures
==============  ==============================================================================

Every stage resumes: renders and label shards that exist are skipped, training continues from its
last checkpoint, and evaluation / planning are recomputed only when what they read changed.
``W/stages.json`` keeps each stage's wall time (the report's time table). ``dggn_jax.layout`` makes
every one of these paths.
"""

from __future__ import annotations

import dataclasses
import json
import os
import sys
import threading
import time
from pathlib import Path

import numpy as np

from dggn_jax import compile_clock, layout, versions, workdir_lock
from dggn_jax.io import atomic_write_json, read_json
from dggn_jax.recipe import Recipe

STAGES = ("objects", "render", "label", "eval_label", "train_shape", "train_dggn", "train_baseline",
          "train_oracle", "evaluate", "plan", "report")
TRAIN_RUNS = {"train_shape": ("dggn", "shape"), "train_dggn": ("dggn", "outcome"),
              "train_baseline": ("baseline", "outcome"), "train_oracle": ("oracle", "outcome")}
OUTCOME_STAGES = ("train_dggn", "train_baseline", "train_oracle")
# What Pipeline._record adds to a stage's own info in stages.json: its times and where it finished.
RECORD_KEYS = ("seconds", "finished", "calls", "seconds_all_calls", "host", "packages")
# The stages the shape network's training does not depend on: with ``overlap`` it trains on the
# accelerator while they label grasps on the CPU cores (C MuJoCo).
BESIDE_SHAPE = ("label", "eval_label")
JOIN_S = 8.0  # on an interrupt, how long to wait for a stage training beside it to checkpoint


def overlap_pays(recipe: Recipe) -> bool:
  """Whether training the shape network beside the labelling should save wall time: both label
  sections run C MuJoCo (the CPU cores) and JAX has an accelerator. On a CPU-only machine the two
  would share the cores, and MJX labelling would share the accelerator (MuJoCo Warp's cannot:
  ``Pipeline._refuse_overlap_with_warp``)."""
  if any(recipe.label_job(w).backend != "mujoco" for w in ("label", "eval_label")):
    return False
  import jax
  return jax.default_backend() != "cpu"


def overlap_modes(recipe: Recipe, choice: str) -> tuple[bool, bool]:
  """(beside, ahead) for ``--overlap`` ``choice``: ``beside`` trains the shape network while the
  labelling runs; ``ahead`` compiles the later stages' programs in a thread (``Pipeline.
  _start_precompile``: from the shape network's first step on, once the labels exist) and, beside
  C MuJoCo labelling, initialises the networks in another. on: both; off: neither; auto: ``ahead``
  wherever JAX has an accelerator, ``beside`` where it pays too (``overlap_pays``: C MuJoCo labels).
  On a CPU the threads would take the training's cores. Nothing ahead runs beside a stage's own
  compile or GPU labelling: measured, both cost the stage beside them more than they saved
  (docs/performance.md, "Compiling ahead")."""
  if choice not in ("auto", "on", "off"):
    raise ValueError(f"overlap must be auto, on or off, got {choice!r}")
  if choice != "auto":
    return choice == "on", choice == "on"
  import jax
  return overlap_pays(recipe), jax.default_backend() != "cpu"


def objects_dir(recipe: Recipe, workdir: Path) -> Path:
  return Path(recipe.objects.path) if recipe.objects.path else layout.objects_dir(workdir)


class Pipeline:
  """Runs stages of one recipe in one workdir, sharing what stages load (renders, parameters)."""

  def __init__(self, recipe: Recipe, workdir: str | os.PathLike, progress: bool = True,
               overlap: bool = False, ahead: bool | None = None):
    """``overlap``: train the shape network (``train_shape``) in a thread while ``label`` and
    ``eval_label`` run, which it does not need; worth it when they label on the CPU (C MuJoCo)
    and training runs on an accelerator (``overlap_pays``). ``ahead`` (default: as ``overlap``):
    compile the outcome stages' and the scoring programs in a thread while the shape network
    trains (``_start_precompile``) and, when C MuJoCo labels, initialise the networks in another
    while the data stages run (``overlap_modes``)."""
    self.recipe, self.workdir, self.progress, self.overlap = recipe, Path(workdir), progress, overlap
    self.ahead = overlap if ahead is None else ahead
    if "warp" in [recipe.label_job(w).backend for w in ("label", "eval_label")] + [recipe.plan.backend]:
      from dggn_jax.sim.warp import leave_gpu_memory_to_warp
      leave_gpu_memory_to_warp()  # before anything starts JAX's GPU backend
    self._check_objects_path()
    workdir_lock.make_workdir(self.workdir)
    if not layout.recipe_file(self.workdir).exists():
      self._check_foreign_entries()  # before the lock file: a refused folder is left as it was
    self._hold = workdir_lock.hold(self.workdir, owner=self)  # before the first write, till close()
    self._stage_data = None
    self._test_data = None
    self._params: dict = {}  # (model, stage) -> restored params; dropped when that stage trains
    self._prebuilt: dict = {}  # (model, stage) -> its initial (graphdef, params), or the error
    self._prebuilder: threading.Thread | None = None
    self._precompiler: threading.Thread | None = None
    self._precompiled: dict | None = None  # what the precompiling thread did for evaluate and plan
    self._precompiled_runs: dict = {}  # training stage -> what it did for that stage
    self._compiled_ahead: dict = {}  # training stage -> Event, set when its programs are compiled
    self._labels_done = threading.Event()  # no label stage of the run is left: the labels are final
    self._order: list[str] = []  # the stages of the run under way
    self._warp_kernels: dict | None = None  # what the early MuJoCo Warp kernel compile did
    self._searched = None  # the planning searches (plan and the precompiling thread both ask)
    self._executor = None  # (plan's simulator, its scenes): made by evaluate or plan (_plan_executor)
    self._lock = threading.Lock()  # stages.json and the shared data, with a stage in a thread
    self._stop = threading.Event()  # asks a stage training in a thread to checkpoint and stop
    try:
      self._check_recipe()
    except BaseException:
      self.close()  # refused: another run may have this workdir at once
      raise

  def close(self) -> None:
    """Lets another process run in the workdir (also done when this object is collected)."""
    self._hold.release()

  def _check_objects_path(self) -> None:
    """``[objects] path`` names an object set: checked before anything is written."""
    path = self.recipe.objects.path
    if path and not (Path(path) / "manifest.json").is_file():
      what = "does not exist" if not Path(path).exists() else "is not an object set (no manifest.json)"
      raise FileNotFoundError(f"[objects] path {path} {what}; give the directory of a set made with "
                              "`dggn objects generate` or `dggn objects import`, or drop path to use [objects] set")

  # ------------------------------------------------------------------------------------------------
  def _check_recipe(self) -> None:
    """A workdir belongs to one recipe's data sections; later sections may change (retraining)."""
    path = layout.recipe_file(self.workdir)
    mine = json.loads(json.dumps(self.recipe.to_dict()))  # tuples as the stored JSON has them
    if not path.exists():
      self._check_foreign_entries()
    else:
      old = read_json(path)
      for k in ("perturbation", "objects", "render", "label", "eval_label", "gripper"):
        # a field newer than the stored recipe counts as equal while it holds its default
        default = json.loads(json.dumps(dataclasses.asdict(type(getattr(self.recipe, k))())))
        if {**default, **(old.get(k) or {})} != mine[k]:
          raise ValueError(f"{self.workdir} was made with another [{k}] section ({old.get(k)} vs "
                           f"{mine[k]}); use a new --workdir for this recipe")
    atomic_write_json(path, mine)

  def _check_foreign_entries(self) -> None:
    """A workdir without ``recipe.json`` holds nothing a run did not write: the stages would write
    ``objects/``, ``results/``, ``report/``... beside (and over) whatever else is there."""
    foreign = sorted(p.name for p in self.workdir.iterdir()
                     if p.name not in layout.ENTRIES and not p.name.startswith("."))
    if foreign:
      shown = ", ".join(foreign[:5]) + (f" and {len(foreign) - 5} more" if len(foreign) > 5 else "")
      raise ValueError(f"{self.workdir} is not a dggn workdir (no recipe.json) and holds other files "
                       f"({shown}); the stages would write {', '.join(sorted(layout.ENTRIES - {layout.XLA_CACHE, layout.LOCK}))} "
                       "there. Use a new or empty --workdir")

  def _record(self, stage: str, seconds: float, info: dict, completed: bool = True) -> None:
    """``W/stages.json``: per stage the last call's seconds and info, and every call's seconds
    (``calls``; one interrupted by a signal or an error has ``completed: false``), so a stage that
    took several calls (a resumed run) shows what it cost in all (``seconds_all_calls``). A finished
    stage also records the machine and the packages it finished under (``host``, ``packages``),
    which the report compares with its own."""
    with self._lock:
      self._record_locked(stage, seconds, info, completed)

  def _record_locked(self, stage: str, seconds: float, info: dict, completed: bool) -> None:
    path = layout.stages_file(self.workdir)
    rec = read_json(path) if path.exists() else {}
    now = time.strftime("%Y-%m-%d %H:%M:%S")
    prev = rec.get(stage, {})
    calls = prev.get("calls", []) + [{"seconds": round(seconds, 2), "at": now, "completed": completed}]
    total = round(sum(c["seconds"] for c in calls), 2)
    if completed:
      rec[stage] = {**info, "seconds": round(seconds, 2), "finished": now, "calls": calls,
                    "seconds_all_calls": total,  # the wall time, not a stage's own "seconds"
                    "host": versions.host_line(), "packages": versions.versions_line()}
    else:
      rec[stage] = dict(prev, calls=calls, seconds_all_calls=total)
    atomic_write_json(path, rec)

  def run(self, stages=STAGES) -> dict:
    unknown = [s for s in stages if s not in STAGES]
    if unknown:
      raise ValueError(f"unknown stages {unknown}; the stages are {', '.join(STAGES)}")
    order = [s for s in STAGES if s in stages]
    times: dict = {}
    compile_clock.install()
    self._stop.clear()  # a run that failed earlier on this object left it set
    if self.overlap:
      self._refuse_overlap_with_warp(order)
    self._order = order
    # the networks' initialisers in a thread from the start, beside C MuJoCo labelling only: beside
    # GPU labelling (MJX, Warp: its graph captures admit no launch beside) or a training stage's
    # start they cost more than they save (overlap_modes)
    labels = [s for s in order if s in BESIDE_SHAPE]
    prebuild = self.ahead and labels and not any(self._labels_on_accelerator(s) for s in labels) \
        and any(s in order for s in TRAIN_RUNS)
    beside = None  # (thread, outcome box) of train_shape while it runs beside the labelling
    try:
      for i, stage in enumerate(order):
        if not any(s in BESIDE_SHAPE for s in order[i:]):
          self._labels_done.set()  # (the precompiling thread waits for the final labels)
        if beside is not None and (stage not in BESIDE_SHAPE or "error" in beside[1]):
          times["train_shape"] = self._join(beside)  # a failure beside is raised before the next stage
          beside = None
        if i == 0 and prebuild:
          self._start_prebuild(order)
        if stage != "objects" and "label" in order[i:]:
          self._start_warp_kernels()
        if stage in times:  # train_shape, done beside the labelling
          continue
        if self.ahead and stage in OUTCOME_STAGES + ("evaluate", "plan"):
          self._start_precompile(order)  # unless train_shape's first step has started it (once)
        if beside is None and self.overlap and stage in BESIDE_SHAPE and "train_shape" in order:
          beside = self._beside("train_shape", order.index("train_shape"), len(order), labels)
          beside[0].start()  # after the assignment: an interrupt from here on finds the thread
        times[stage] = self._run_stage(stage, i, len(order))
      if beside is not None:
        times["train_shape"] = self._join(beside)
        beside = None
      self._labels_done.set()
    except BaseException as e:
      if beside is not None:
        self._stop_beside(beside[0], signal=isinstance(e, KeyboardInterrupt))
      raise
    return times

  def _labels_on_accelerator(self, stage: str) -> bool:
    """Whether label stage ``stage`` simulates with JAX's accelerator (MJX-JAX or MuJoCo Warp)."""
    if self.recipe.label_job(stage).backend == "mujoco":
      return False
    import jax
    return jax.default_backend() != "cpu"

  def _refuse_overlap_with_warp(self, order: list[str]) -> None:
    """Overlap trains on the GPU while the labelling runs; with MuJoCo Warp labels on that GPU the
    two cannot share it: Warp captures CUDA graphs on the stream XLA gives it, which is the one
    the training thread launches on, and a launch during a capture fails
    (CUDA_ERROR_STREAM_CAPTURE_UNSUPPORTED in train_shape, then in the label stage)."""
    warp = [w for w in BESIDE_SHAPE if w in order and self.recipe.label_job(w).backend == "warp"]
    if not warp or "train_shape" not in order:
      return
    import jax
    if jax.default_backend() == "gpu":
      raise ValueError(f"overlap (--overlap on) cannot train the shape network on the GPU while {' and '.join(warp)} "
                       "label with MuJoCo Warp on it: Warp's CUDA-graph captures and the training's launches "
                       "share one stream and the launches fail (CUDA_ERROR_STREAM_CAPTURE_UNSUPPORTED). Run "
                       "with --overlap off (auto turns it off for Warp labels), or label with C MuJoCo "
                       "(--set label.job.backend=\"mujoco\") to overlap.")

  def _stop_beside(self, thread: threading.Thread, signal: bool) -> None:
    """Asks the stage training beside a failed one to checkpoint and stop, and waits for it: until
    it has (training polls at logged steps, so a compile or a checkpoint save in flight finishes
    first), or for an interrupt (a SIGTERM from ``timeout -k`` is followed by a SIGKILL) ``JOIN_S``
    seconds; then leaves at once, as a Python exit with JAX working in a thread aborts."""
    self._stop.set()
    thread.join(JOIN_S if signal else None)
    if thread.is_alive():
      print(f"\ntrain_shape did not stop within {JOIN_S:g} s (compiling or saving); leaving without it: "
            "its last checkpoint is kept and a later call resumes from there", file=sys.stderr, flush=True)
      sys.stdout.flush()
      os._exit(130)

  def _run_stage(self, stage: str, i: int, n: int, beside: tuple = ()) -> float:
    note = f" (beside {', '.join(beside)})" if beside else ""
    print(f"\n== [{i + 1}/{n}] {stage}{note} ==", flush=True)
    t0, c0 = time.perf_counter(), compile_clock.seconds()
    try:
      info = getattr(self, f"stage_{stage}")() or {}
    except BaseException:  # killed (SIGTERM / Ctrl-C) or failed: keep what the call cost
      self._record(stage, time.perf_counter() - t0, {}, completed=False)
      raise
    dt = time.perf_counter() - t0
    compiling = compile_clock.seconds() - c0  # this thread's JAX compilation within dt
    if compiling > 0:
      info = dict(info, compile_s=round(compiling, 2))
    self._record(stage, dt, dict(info, beside=list(beside)) if beside else info)
    print(f"== {stage}{note}: {dt:.1f} s {json.dumps(info, default=str)[:300]}", flush=True)
    return dt

  def _beside(self, stage: str, i: int, n: int, beside: list) -> tuple:
    """(thread, box): the thread (not started) runs ``stage``; the box gets its seconds or error."""
    box: dict = {}

    def work():
      try:
        box["seconds"] = self._run_stage(stage, i, n, tuple(beside))
      except BaseException as e:  # noqa: BLE001 - raised again in the main thread by _join
        if not self._stop.is_set():  # said now, not only when the labelling beside it is done
          print(f"\n{stage} (beside {', '.join(beside)}) failed: {type(e).__name__}: {e}",
                file=sys.stderr, flush=True)
        box["error"] = e

    return threading.Thread(target=work, name=f"dggn-{stage}", daemon=True), box

  @staticmethod
  def _join(beside: tuple) -> float:
    thread, box = beside
    thread.join()
    if "error" in box:
      raise box["error"]
    return box["seconds"]

  # ------------------------------------------------------------------------------------------------
  def stage_objects(self) -> dict:
    from dggn_jax.objects.sets import ObjectSet, generate_standard_set
    out = objects_dir(self.recipe, self.workdir)
    if self.recipe.objects.path or (out / "manifest.json").exists():
      objset = ObjectSet.load(out)
      if not self.recipe.objects.path and objset.name != self.recipe.objects.set:
        raise ValueError(f"{out} holds the set {objset.name!r}, the recipe wants {self.recipe.objects.set!r}")
      missing = objset.empty_splits()
      if missing:  # found now, not after the minutes of rendering and labelling before training
        raise ValueError(f"the object set at {out} has no {' and no '.join(missing)} objects: the pipeline "
                         "trains on the train split, validates on val and evaluates on test; add some with "
                         f"`dggn objects import FILE... --set {out} --category C --split {missing[0]}`")
      return {"objects": len(objset), "generated": False}
    objset = generate_standard_set(self.recipe.objects.set, out, self.recipe.objects.seed,
                                   progress=self.progress)
    return {"objects": len(objset), "generated": True}

  def stage_render(self) -> dict:
    from dggn_jax.render_cli import render_workdir
    from dggn_jax.rig import DEFAULT_RIG
    r = self.recipe.render
    rig = dataclasses.replace(DEFAULT_RIG, height=r.image_size, width=r.image_size)
    return render_workdir(objects_dir(self.recipe, self.workdir), self.workdir,
                          scenes_per_object=r.scenes_per_object, seed=r.seed, views="all",
                          workers=r.workers or os.cpu_count() or 1, backend=r.backend,
                          progress=self.progress, rig=rig)

  def _label(self, which: str, splits: list[str], balanced: bool) -> dict:
    from dggn_jax.sim.cli import _workdir_scenes
    from dggn_jax.sim.label import label_scenes
    scenes = _workdir_scenes(self.workdir, objects_dir(self.recipe, self.workdir), splits)
    section = getattr(self.recipe, which)
    t0 = time.perf_counter()
    stats: dict = {}
    paths = label_scenes(scenes, layout.labels_dir(self.workdir, balanced), self.recipe.trial_settings(which),
                         section.seed, job=self.recipe.label_job(which), gripper=self.recipe.gripper,
                         progress=self.progress, stats=stats)
    from dggn_jax.data.shards import read_meta  # label_scenes wrote or validated each shard
    metas = [read_meta(p) for p in paths]
    counts = [m["counts"] for m in metas]
    n = sum(c["grasps"] for c in counts)
    by_cat: dict = {}
    for m in metas:
      row = by_cat.setdefault(m["object"]["category"], {"scenes": 0, "grasps": 0, "successes": 0, "seeds": 0})
      row["scenes"] += 1
      row["grasps"] += m["counts"]["grasps"]
      row["successes"] += m["counts"]["successes"]
      row["seeds"] += m["counts"]["seeds_found"]
    return {"shards": len(paths), "grasps": n, "successes": sum(c["successes"] for c in counts),
            "success_rate": sum(c["successes"] for c in counts) / max(n, 1),
            "in_collision_rate": sum(c["in_collision"] for c in counts) / max(n, 1),
            "seeds_found": sum(c["seeds_found"] for c in counts),
            "seeds_unverified": sum(c.get("seeds_unverified", 0) for c in counts),
            "drawn": sum(c["drawn"] for c in counts),
            "law": self.recipe.perturbation_laws()["train" if which == "label" else "test"],
            "by_category": by_cat,
            "seconds_this_run": round(time.perf_counter() - t0, 2),
            **({"mjx": _mjx_summary(stats)} if stats.get("groups") else {})}

  def stage_label(self) -> dict:
    out = self._label("label", ["train"], balanced=False)
    if self._warp_kernels is not None:
      out["warp_kernels_ahead"] = dict(self._warp_kernels)
    return out

  def _start_warp_kernels(self) -> None:
    """With MuJoCo Warp labels on a GPU: compile MuJoCo Warp's kernels in a thread from the first
    stage after ``objects`` on (beside the rendering, which casts rays on the CPU cores), for the
    trial model of a scene of the set's first training object. The label stage's warm-up then
    finds them loaded or loading (``warp_kernels.compile_kernels`` compiles each module once per
    process). MuJoCo Warp generates its kernels from the model's geom types and options, not
    its objects' shapes: the convex collision kernel (the longest of the kernel loads) is one per
    pair of geom types, the same for every object of the set.
    Once per pipeline; a failure here is only reported (the warm-up compiles what is missing)."""
    if self._warp_kernels is not None or self.recipe.label_job("label").backend != "warp":
      return
    from dggn_jax.sim.label import _warm_up_pays
    if not _warm_up_pays():
      return
    self._warp_kernels = box = {"finished": False}  # (read by the label stage as it is then)

    def work():
      t0 = time.perf_counter()
      try:
        from dggn_jax.objects.sets import ObjectSet
        from dggn_jax.scenes import sample_scene, scene_rng
        from dggn_jax.sim.model import build_trial_model
        from dggn_jax.sim.warp import CONTACTS_PER_GRASP, ROWS_PER_GRASP, quiet_warp
        from dggn_jax.sim.warp_kernels import compile_kernels
        quiet_warp()  # before anything starts Warp
        objset = ObjectSet.load(objects_dir(self.recipe, self.workdir))
        name = objset.names("train")[0]
        asset = objset.asset(name)
        pose, _ = sample_scene(asset, scene_rng(self.recipe.render.seed, name))
        tm = build_trial_model(asset, pose, self.recipe.gripper, self.recipe.trial_settings("label"))
        batch = self.recipe.label_job("label").batch_size
        box.update(compile_kernels([tm.mj_model, tm.check_model], [batch], CONTACTS_PER_GRASP,
                                   ROWS_PER_GRASP), object=name)
      except Exception as e:  # noqa: BLE001 - the label stage compiles for itself and reports
        box["error"] = f"{type(e).__name__}: {e}"[:300]
      box.update(seconds=round(time.perf_counter() - t0, 2), finished=True)

    threading.Thread(target=work, name="dggn-warp-kernels", daemon=True).start()

  def stage_eval_label(self) -> dict:
    """The balanced sets of the val scenes (the validation set) and the test scenes, labelled
    with one job: model selection sees sets built exactly like the test's."""
    return self._label("eval_label", ["val", "test"], balanced=True)

  # ------------------------------------------------------------------------------------------------
  def model_config(self, model: str):
    """The network of ``model``: the baseline has no geometry; DGGN and the oracle (DGGN's network
    fed the true voxels) share one config."""
    return dataclasses.replace(self.recipe.model, use_geometry=model != "baseline")

  def run_dir(self, model: str, stage: str, seed: int = 0) -> Path:
    return layout.run_dir(self.workdir, model, stage, seed)

  def seeds(self, stage: str) -> range:
    """The training seeds of a stage: the recipe's ``seeds`` for outcome networks, one shape network."""
    return range(self.recipe.seeds if stage == "outcome" else 1)

  def runs(self) -> list[tuple[str, str, int]]:
    """Every (model, stage, seed) training run of the recipe."""
    models = [("dggn", "shape")] + [(m, "outcome") for m in self.recipe.outcome_models()]
    return [(m, st, k) for m, st in models for k in self.seeds(st)]

  def params(self, model: str, stage: str, seed: int = 0):
    """The trained parameters of a run, restored once per pipeline run (evaluation, planning and
    the report's figures all ask; a restore costs seconds) and again after that stage trains."""
    from dggn_jax.train.checkpoint import has_config
    from dggn_jax.train.cli import load_params
    d = self.run_dir(model, stage, seed)
    if not has_config(layout.checkpoints_dir(d)):
      raise FileNotFoundError(f"no trained {model} {stage} network in {d}; run the train_ stages first")
    with self._lock:
      if (model, stage, seed) not in self._params:
        self._params[model, stage, seed] = load_params(d, self.model_config(model))
      return self._params[model, stage, seed]

  def checkpoint_step(self, model: str, stage: str, seed: int = 0) -> int | None:
    from dggn_jax.train.checkpoint import Checkpointer, has_config, load_config
    d = layout.checkpoints_dir(self.run_dir(model, stage, seed))
    if not has_config(d):
      return None
    ckpt = Checkpointer(d, load_config(d))
    step = ckpt.latest_step()
    ckpt.close()
    return step

  def selected_step(self, model: str, stage: str, seed: int = 0) -> int | None:
    """The step of the best validation pass whose parameters the run's users get (``keep_best``),
    or None where the run keeps none (they get its latest checkpoint)."""
    from dggn_jax.train.checkpoint import BestParams
    sel = BestParams(layout.best_dir(self.run_dir(model, stage, seed))).selection()
    return None if sel is None else sel["step"]

  def stage_data(self, grasps: bool = True):
    """The train / val views (loaded once), with their grasps when ``grasps`` (the shape stage
    needs none: it may run before the labels exist)."""
    with self._lock:
      from dggn_jax.train.datasets import add_grasps, load_stage_data
      need_grasps = grasps and (self._stage_data is None or self._stage_data.train_grasps is None)
      if need_grasps:  # before the renders load: labels of another hand are refused at once
        self._check_hand(balanced=False)
      if self._stage_data is None:
        self._stage_data = load_stage_data(self.workdir, grasps=False)
      if need_grasps:
        self._stage_data = add_grasps(self._stage_data, self.workdir)
      return self._stage_data

  def _check_hand(self, balanced: bool) -> None:
    """The shards of ``W/labels`` (``balanced``: ``W/labels_eval``) were labelled with the recipe's
    hand (shards labelled apart, with ``dggn label --gripper``, may not have been), which the outcome
    networks draw."""
    from dggn_jax.data.shards import labelled_gripper
    label_dir = layout.labels_dir(self.workdir, balanced)
    hand, mine = labelled_gripper(label_dir), self.recipe.gripper.to_dict()
    if hand != mine:
      diff = "; ".join(f"{k} {hand[k]} (labels) vs {mine[k]} (recipe)" for k in mine if hand[k] != mine[k])
      raise ValueError(f"{label_dir} was labelled with another gripper than the recipe's "
                       f"[gripper] ({diff}): set [gripper] to the labels' hand (--set gripper.KEY=VALUE) "
                       "or label again in a new --workdir")

  def _train(self, stage_name: str) -> dict:
    """Train a stage's run of every training seed; the record is seed 0's, with ``seeds``
    listing each seed's steps and validation figures."""
    model, stage = TRAIN_RUNS[stage_name]
    if stage == "outcome" and model not in self.recipe.outcome_models():
      return {"skipped": f"[evaluate] {model} = false"}
    waited = self._wait_compiled_ahead(stage_name)
    per_seed = [self._train_seed(stage_name, seed) for seed in self.seeds(stage)]
    out = dict(per_seed[0])
    if len(per_seed) > 1:
      keep = ("step", "loss", "accuracy", "best", "out_of_time")
      out["seeds"] = [{k: r[k] for k in keep if k in r} for r in per_seed]
    if stage_name in self._precompiled_runs:
      out["precompiled"] = dict(self._precompiled_runs[stage_name], waited_s=waited)
    return out

  def _train_seed(self, stage_name: str, seed: int) -> dict:
    from dggn_jax.train.loop import train_stage
    model, stage = TRAIN_RUNS[stage_name]
    cfg = self.recipe.training(model, stage, seed)
    with self._lock:
      self._params.pop((model, stage, seed), None)  # its checkpoint is about to change
    init = self.params("dggn", "shape") if model != "baseline" and stage == "outcome" else None
    initial, ahead_s = self._take_prebuilt(model, stage) if seed == 0 else (None, None)
    # the shape network's first step compiled: the later stages' programs compile beside its training
    on_compiled = (lambda: self._start_precompile(self._order)) if self.ahead and stage_name == "train_shape" else None
    if len(self.seeds(stage)) > 1:
      print(f"-- {stage_name}: training seed {seed} of {len(self.seeds(stage))} --", flush=True)
    out = train_stage(self.model_config(model), cfg, self.stage_data(grasps=stage == "outcome"),
                      self.run_dir(model, stage, seed), init_params=init, progress=self.progress,
                      should_stop=self._stop.is_set, initial=initial, on_compiled=on_compiled)
    params = out.pop("params")
    if out["out_of_time"] and self._stop.is_set():  # stopped because a stage beside it failed
      raise KeyboardInterrupt(f"{stage_name} stopped at step {out['step']} (checkpointed)")
    with self._lock:
      self._params[model, stage, seed] = params  # those of its last checkpoint: no restore to read them
    if ahead_s is not None:
      out["initialised_ahead_s"] = ahead_s
    return out

  def _wait_compiled_ahead(self, stage_name: str) -> float:
    """Waits until the precompiling thread has compiled that stage's programs, if it is to (the
    stage would otherwise compile the same programs beside it); the seconds waited."""
    done = self._compiled_ahead.get(stage_name)
    t0 = time.perf_counter()
    while done is not None and not done.wait(0.1):
      if self._precompiler is None or not self._precompiler.is_alive():
        break
    return round(time.perf_counter() - t0, 2)

  def _start_prebuild(self, order: list[str]) -> None:
    """Initialise the networks of the training stages in ``order`` that start afresh (no
    checkpoint) in a thread, while the data stages run: their initialisers compile for 10-20 s a
    network. ``_take_prebuilt`` hands each to its stage once."""
    from dggn_jax.models import build
    runs = [TRAIN_RUNS[s] for s in order if s in TRAIN_RUNS]
    runs = [r for r in runs if self.checkpoint_step(*r) is None]
    if not runs:
      return

    def work():
      for model, stage in runs:
        if self._stop.is_set():
          return
        t0 = time.perf_counter()
        try:
          built = build(self.model_config(model), self.recipe.training(model, stage).seed)
        except Exception as e:  # noqa: BLE001 - the stage builds its own and reports what fails
          built = e
        self._prebuilt[model, stage] = (built, round(time.perf_counter() - t0, 2))

    self._prebuilder = threading.Thread(target=work, name="dggn-prebuild", daemon=True)
    self._prebuilder.start()

  def _take_prebuilt(self, model: str, stage: str) -> tuple:
    """((graphdef, params), seconds it took) prebuilt for that run, waiting for it if under way;
    (None, None) if none (or it failed: the stage builds its own)."""
    thread = self._prebuilder
    if thread is None:
      return None, None
    while (model, stage) not in self._prebuilt and thread.is_alive():
      thread.join(0.05)
    built, seconds = self._prebuilt.pop((model, stage), (None, None))
    return (None, None) if built is None or isinstance(built, Exception) else (built, seconds)

  def stage_train_shape(self) -> dict:
    return self._train("train_shape")

  def stage_train_dggn(self) -> dict:
    return self._train("train_dggn")

  def stage_train_baseline(self) -> dict:
    return self._train("train_baseline")

  def stage_train_oracle(self) -> dict:
    return self._train("train_oracle")

  # ------------------------------------------------------------------------------------------------
  def test_data(self):
    """The test scenes, their views and balanced evaluation grasps; loaded once per pipeline run
    (evaluate, plan and report all read them)."""
    with self._lock:  # the precompiling thread asks too
      return self._test_data_locked()

  def _test_data_locked(self):
    if self._test_data is None:
      from dggn_jax.scenes import load_scenes
      from dggn_jax.train.datasets import load_grasps, load_renders
      scenes = [s for s in load_scenes(layout.scenes_file(self.workdir)) if s.split == "test"]
      self._check_hand(balanced=True)
      ids = [s.scene_id for s in scenes]
      views, _ = load_renders(self.workdir, ids)
      self._test_data = (scenes, views, load_grasps(self.workdir, ids, balanced=True))
    return self._test_data

  def _searches(self):
    """The planning searches of the recipe's [plan] over the test scenes' balanced sets (made once
    per pipeline run: plan and the precompiling thread both ask)."""
    if self._searched is None:
      from dggn_jax import plan_eval
      from dggn_jax.data.shards import read_shard
      cfg = self.recipe.plan
      scenes, _, _ = self.test_data()
      shards = [read_shard(layout.shard_file(self.workdir, s.scene_id, balanced=True))[0] for s in scenes]
      self._searched = plan_eval.make_searches(
          shards, self.view_angles(scenes[0].scene_id), repeats=cfg.repeats, elevation=cfg.elevation,
          max_seeds_per_scene=cfg.max_seeds_per_scene, seed=cfg.seed)
    return self._searched

  def scoring_calls(self, plan: bool = True) -> list[tuple[int, int]]:
    """The (observations, actions) shapes of the network calls evaluate and (with ``plan``) plan
    make (``evaluate.grouped_logits`` at the recipe's [evaluate] batch): one compiled program each."""
    from dggn_jax import evaluate, plan_eval
    _, _, grasps = self.test_data()
    batch = self.recipe.evaluate.batch
    _, counts = np.unique(np.asarray(grasps.scene), return_counts=True)
    shapes = []
    if len(counts):  # evaluate: every grasp of a scene scored from one view (view_logits)
      shapes.append((evaluate.call_rows(len(counts), int(counts.max()), batch), int(counts.max())))
    if plan:
      m = len(self._searches().scene)
      for name in self.recipe.plan.planners:
        k = plan_eval.make_planner(name, self.recipe.plan).num_candidates
        shapes.append((evaluate.call_rows(m, k, batch), k))
    return list(dict.fromkeys(shapes))

  def _start_precompile(self, order: list[str]) -> None:
    """Compile, in a thread and into JAX's persistent compilation cache, the programs of the stages
    of ``order`` still to come: the train step, validation sampler and evaluation of each outcome
    network that starts afresh (``loop.precompile_stage``), then evaluate's and plan's scoring
    programs for both models. Started once: when the shape network's first step has compiled
    (``_train``; it then compiles beside the training, whose GPU steps leave the host's cores
    idle), else when the first later stage begins. It waits for the labels to be final (with C
    MuJoCo labels the shape network trains beside the labelling). A training stage waits for its
    programs (``_wait_compiled_ahead``), evaluate and plan for the thread, then load them instead
    of compiling (cold, these compiles took about half of an outcome stage's one-minute budget and
    most of evaluate; docs/performance.md). Only with the persistent cache on."""
    import jax
    if not jax.config.jax_compilation_cache_dir or self._precompiler is not None:
      return
    runs = [s for s in order if s in OUTCOME_STAGES and TRAIN_RUNS[s][0] in self.recipe.outcome_models()
            and self.checkpoint_step(*TRAIN_RUNS[s]) is None]
    scoring = {"evaluate", "plan"} & set(order)
    if not runs and not scoring:
      return
    for stage in runs:
      self._compiled_ahead[stage] = threading.Event()

    def work():
      from dggn_jax.train.loop import precompile_stage
      self._labels_done.wait()
      for stage in runs:
        t0, c0 = time.perf_counter(), compile_clock.seconds()
        try:
          if self._stop.is_set():
            return
          model, part = TRAIN_RUNS[stage]
          n = precompile_stage(self.model_config(model), self.recipe.training(model, part), self.stage_data())
          self._precompiled_runs[stage] = {"programs": n, "seconds": round(time.perf_counter() - t0, 2),
                                           "compile_s": round(compile_clock.seconds() - c0, 2)}
        except Exception as e:  # noqa: BLE001 - the stage then compiles for itself
          self._precompiled_runs[stage] = {"error": f"{type(e).__name__}: {e}"[:300]}
        finally:
          self._compiled_ahead[stage].set()
      if scoring and not self._stop.is_set():
        self._precompile_scoring("plan" in order)

    self._precompiler = threading.Thread(target=work, name="dggn-precompile", daemon=True)
    self._precompiler.start()

  def _precompile_scoring(self, plan: bool) -> None:
    """Evaluate's (and with ``plan``, plan's) scoring programs for both models (``scoring_calls``)."""
    import jax
    from jax.sharding import NamedSharding, PartitionSpec
    from dggn_jax import evaluate
    from dggn_jax.models import build
    from dggn_jax.train.steps import data_mesh
    t0, c0 = time.perf_counter(), compile_clock.seconds()
    try:
      scenes, views, _ = self.test_data()
      height, width = views.depth.shape[-2:]
      calls = self.scoring_calls(plan)
      # the trained parameters are replicated over the data mesh: that sharding is in the program
      rep = NamedSharding(data_mesh(), PartitionSpec())
      shapes = {}  # model -> (graphdef, its parameters' shapes with that sharding)
      for model in ("baseline", "dggn"):
        graphdef, abstract = build(self.model_config(model), abstract=True)
        shapes[model] = graphdef, jax.tree.map(lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype, sharding=rep), abstract)
        for m, k in calls:
          if self._stop.is_set():
            return
          evaluate.precompile_grouped(*shapes[model], m, k, height, width)
      # evaluate's single-view shape quality, from the DGGN's (shape-stage) parameters
      evaluate.precompile_shape_quality(*shapes["dggn"], self.recipe.model, views,
                                        self.voxels([scenes[0].scene_id]))
      self._precompiled = {"programs": 2 * len(calls) + 1, "seconds": round(time.perf_counter() - t0, 2),
                           "compile_s": round(compile_clock.seconds() - c0, 2)}
    except Exception as e:  # noqa: BLE001 - evaluate and plan then compile for themselves
      self._precompiled = {"error": f"{type(e).__name__}: {e}"[:300]}

  def _wait_precompile(self) -> dict | None:
    """Waits for the precompiling thread; what it did (None if it did not run)."""
    if self._precompiler is not None:
      self._precompiler.join()
    return self._precompiled

  def view_angles(self, scene_id: str) -> np.ndarray:
    from dggn_jax.render_cli import read_render
    return np.asarray(read_render(layout.render_file(self.workdir, scene_id), ("angles",))["angles"], np.float64)

  def voxels(self, scene_ids) -> np.ndarray:
    from dggn_jax.train.datasets import load_voxels
    return load_voxels(self.workdir, scene_ids)

  def _fingerprint(self, section: str) -> dict:
    from dggn_jax.data.shards import shard_files
    return {"section": self.recipe.section_hash(section), "model": self.recipe.section_hash("model"),
            "seeds": self.recipe.seeds, "oracle": self.recipe.evaluate.oracle,
            "checkpoints": {layout.run_entry(*r): self.checkpoint_step(*r) for r in self.runs()},
            "selected": {layout.run_entry(*r): self.selected_step(*r) for r in self.runs()},
            "eval_shards": [p.name for p in shard_files(layout.labels_dir(self.workdir, balanced=True))]}

  def _cached(self, path: Path, fingerprint: dict):
    if path.exists():
      old = read_json(path)
      if old.get("fingerprint") == fingerprint:
        return old
    return None

  def stage_evaluate(self) -> dict:
    """Tables I-II for every outcome network and training seed (``evaluation.json``: ``outcome``
    the mean over seeds, ``outcome_std`` the spread, ``outcome_seeds`` each seed's table, ``auc``
    per seed, ``paired`` DGGN minus baseline with a t interval across seeds), and shape quality."""
    from dggn_jax import evaluate, stats
    from dggn_jax.models import build
    path = layout.evaluation_file(self.workdir)
    fp = self._fingerprint("evaluate")
    if (hit := self._cached(path, fp)) is not None:
      return {"cached": True, "dggn_all": _all(hit["outcome"]["dggn"])}
    cfg = self.recipe.evaluate
    if "plan" in self._order and self._cached(layout.planning_file(self.workdir), self._fingerprint("plan")) is None:
      self._plan_executor()[0].start()  # plan's C MuJoCo workers start while evaluate scores
    ahead = self._wait_precompile()
    scenes, views, grasps = self.test_data()
    if int(grasps.label.shape[0]) == 0:
      raise ValueError("the test scenes' balanced evaluation sets are empty: every seed was dropped "
                       "(see W/labels_eval shard metadata); raise [eval_label] oversampling or lower its noise")
    angles = self.view_angles(scenes[0].scene_id)
    cats = np.array([s.category for s in scenes])
    voxels = self.voxels([s.scene_id for s in scenes])
    per_seed: dict = {}
    auc: dict = {}
    for model in self.recipe.outcome_models():
      graphdef, _ = build(self.model_config(model), abstract=True)
      for seed in self.seeds("outcome"):
        params = self.params(model, "outcome", seed)
        areas: dict = {}
        per_seed.setdefault(model, []).append(evaluate.outcome_table(
            graphdef, params, views, grasps, cats, angles, elevations=cfg.elevations, batch=cfg.batch,
            azimuths=cfg.azimuths, occupancy=voxels if model == "oracle" else None, auc=areas))
        auc.setdefault(model, []).append(areas)
    outcome, spread = {}, {}
    for model, tables in per_seed.items():
      outcome[model], spread[model] = stats.mean_tables(tables)
    paired = {str(float(el)): stats.paired_interval([t[float(el)]["all"] for t in per_seed["dggn"]],
                                                    [t[float(el)]["all"] for t in per_seed["baseline"]])
              for el in cfg.elevations}
    shape = self.shape_quality()
    counts = {c: int(np.sum(cats[np.asarray(grasps.scene)] == c)) for c in sorted(set(cats))}
    result = {"fingerprint": fp, "outcome": outcome, "outcome_std": spread, "outcome_seeds": per_seed,
              "auc": auc, "paired": paired, "seeds": len(self.seeds("outcome")), "shape": shape,
              "eval_grasps": counts, "eval_success_rate": float(np.mean(np.asarray(grasps.label)))}
    atomic_write_json(path, result)
    return {"dggn_all": _all(outcome["dggn"]), "baseline_all": _all(outcome["baseline"]),
            **({"oracle_all": _all(outcome["oracle"])} if "oracle" in outcome else {}),
            "test_iou": shape["test"]["voxel_iou"], **({"precompiled": ahead} if ahead else {})}

  def shape_quality(self) -> dict:
    """Single-view shape quality of the trained shape network on the test and training scenes
    (``evaluate.shape_quality`` from ``[evaluate] shape_views`` views spread over the rig)."""
    from dggn_jax import evaluate
    from dggn_jax.models import build
    from dggn_jax.scenes import load_scenes
    scenes, views, _ = self.test_data()
    view_ids = _spread_views(self.view_angles(scenes[0].scene_id), self.recipe.evaluate.shape_views)
    graphdef, _ = build(self.model_config("dggn"), abstract=True)
    shape_params = self.params("dggn", "shape")
    shape = {"test": evaluate.shape_quality(graphdef, shape_params, self.recipe.model, views,
                                            self.voxels([s.scene_id for s in scenes]), view_ids,
                                            categories=[s.category for s in scenes])}
    data = self.stage_data(grasps=False)
    tv = [s for s in load_scenes(layout.scenes_file(self.workdir)) if s.split in ("train", "val")]
    train_idx = np.asarray(data.train_scenes)
    shape["train"] = evaluate.shape_quality(
        graphdef, shape_params, self.recipe.model, _take_scenes(data.views, train_idx),
        self.voxels([tv[i].scene_id for i in train_idx]), view_ids)
    return shape

  def stage_plan(self) -> dict:
    import jax
    from dggn_jax import plan_eval
    from dggn_jax.models import build
    path = layout.planning_file(self.workdir)
    fp = self._fingerprint("plan")
    if self._cached(path, fp) is not None:
      return {"cached": True}
    cfg = self.recipe.plan
    self._wait_precompile()
    scenes, views, _ = self.test_data()
    searches = self._searches()
    executor, used = self._plan_executor()
    backend = executor.backend
    remap = {s: k for k, s in enumerate(used)}
    execute = lambda scene_idx, a: executor(np.array([remap[int(i)] for i in scene_idx]), a)
    cats = np.array([s.category for s in scenes])
    per_seed, trajectories, timings = {}, {}, {}
    with executor:  # ends its C MuJoCo worker processes, if it started any
      executor.start()  # (started with evaluate, or now: while the first scoring network compiles)
      for model in ("baseline", "dggn"):
        graphdef, _ = build(self.model_config(model), abstract=True)
        for seed in self.seeds("outcome"):
          params = self.params(model, "outcome", seed)
          for name in cfg.planners:
            t0 = time.perf_counter()
            planner = plan_eval.make_planner(name, cfg)
            res, spent = plan_eval.run_planning(graphdef, params, views, searches, planner, execute,
                                                max_steps=cfg.max_steps, key=jax.random.PRNGKey(cfg.seed + seed),
                                                batch=self.recipe.evaluate.batch)
            row = plan_eval.success_table(res, searches, cats)
            row["seconds"] = round(time.perf_counter() - t0, 2)
            timings.setdefault(name, {}).setdefault(model, []).append(spent)
            per_seed.setdefault(name, {}).setdefault(model, []).append(row)
            if seed == 0:  # the trajectory figure draws the first seed's searches
              trajectories[f"{model}__{name}__actions"] = res.actions
              trajectories[f"{model}__{name}__outcomes"] = res.outcomes
            print(f"plan {model} seed {seed} {name}: {row['all']:.1f}% of {row['searches']} searches "
                  f"({row['seconds']:.0f} s: scoring {spent['score_s']:.0f} s, simulating {spent['grasps']} "
                  f"poses {spent['execute_s']:.0f} s)", flush=True)
      timings["pool_startup_s"] = executor.pool_startup_s  # None: no worker processes
    self._executor = None  # closed: a later run makes another
    tables = {}
    for name, models in per_seed.items():
      t = tables[name] = {m: plan_eval.pooled_row(rows) for m, rows in models.items()}
      t["relative_improvement"] = plan_eval.relative_improvement(t["dggn"], t["baseline"])
    from dggn_jax.io import atomic_write_npz
    atomic_write_npz(layout.trajectories_file(self.workdir), scene=searches.scene,
                     view=searches.view, seed=searches.seed, initial_action=searches.initial_action,
                     **trajectories)
    by_cat = {c: int(n) for c, n in zip(*np.unique(cats[searches.scene], return_counts=True))}
    atomic_write_json(path, {"fingerprint": fp, "tables": tables, "seeds_tables": per_seed,
                             "searches": int(len(searches.scene)), "searches_by_category": by_cat,
                             "seeds": len(self.seeds("outcome")), "backend": backend, "timings": timings})
    return {name: {m: t[m]["all"] for m in ("baseline", "dggn")} for name, t in tables.items()}

  def _plan_executor(self):
    """(executor, the test scenes it simulates) for plan: the simulator of the planners' poses over
    the test scenes the searches start in, made once per pipeline run (evaluate makes it and
    starts its C MuJoCo workers, seconds of start-up, while it scores on the GPU)."""
    if self._executor is None:
      from dggn_jax.sim.cli import _workdir_scenes
      from dggn_jax.sim.executor import SceneExecutor
      scenes, _, _ = self.test_data()
      used = sorted(set(self._searches().scene.tolist()))
      by_id = {t[0]: t for t in _workdir_scenes(self.workdir, objects_dir(self.recipe, self.workdir), ["test"])}
      job = self.recipe.label_job("eval_label")
      executor = SceneExecutor([by_id[scenes[i].scene_id] for i in used], self.recipe.trial_settings("eval_label"),
                               backend=self.recipe.plan.backend or job.backend, gripper=self.recipe.gripper,
                               batch_size=job.batch_size, processes=job.processes)
      self._executor = (executor, used)
    return self._executor

  def stage_report(self) -> dict:
    from dggn_jax import report
    out = report.write_report(self)
    return {"report": str(out)}


def _mjx_summary(stats: dict) -> dict:
  """The MJX labeller's timings for a stage record: seed preparation, simulated grasps and calls,
  compiled programs and what their first (compiling) calls took."""
  groups = stats["groups"]
  sim_s = sum(g["seconds"] for g in groups)
  grasps = sum(g["grasps"] for g in groups)
  new = [g for g in groups if g["new_program"]]
  return {"prepare_s": stats.get("prepare_s"), "simulated": grasps,
          "calls": sum(g["calls"] for g in groups), "simulate_s": round(sim_s, 2),
          "programs_compiled": len(new), "compiling_first_calls_s": round(sum(g["first_call_s"] for g in new), 2),
          "grasps_per_s": round(grasps / max(sim_s, 1e-9), 1)}


def _all(table: dict) -> dict:
  return {el: row["all"] for el, row in table.items()}


def _spread_views(angles: np.ndarray, n: int) -> list[int]:
  """n view indices spread over the rig (every elevation, alternating azimuths)."""
  idx = np.linspace(0, len(angles) - 1, max(1, min(n, len(angles)))).round().astype(int)
  return sorted(set(int(i) for i in idx))


def _take_scenes(views, idx):
  return views.replace(rgb=views.rgb[idx], depth=views.depth[idx], mask=views.mask[idx],
                       view=views.view[idx], projection=views.projection[idx])


def run(recipe: Recipe, workdir, stages=STAGES, progress: bool = True) -> dict:
  pipe = Pipeline(recipe, workdir, progress)
  try:
    return pipe.run(stages)
  finally:
    pipe.close()
