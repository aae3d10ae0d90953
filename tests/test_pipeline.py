"""The recipe format and the whole pipeline end to end on a tiny recipe (CPU, C MuJoCo labels)."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from dggn_jax import pipeline, report
from dggn_jax.cli import main as dggn
from dggn_jax.models import ModelConfig
from dggn_jax.recipe import apply_override, builtin_recipes, changes_from_source, load_recipe, recipe_from_dict
from dggn_jax.train import cli as train_cli
from dggn_jax.train.cli import configs_for
from dggn_jax.train.datasets import render_size
from dggn_jax.train.config import TrainConfig

TINY = {
    "name": "tiny",
    "objects": {"set": "quickstart"},
    "render": {"scenes_per_object": 1, "image_size": 32},
    "perturbation": {"pos_std": 0.01, "rot_std": 0.0873},
    "label": {"job": {"num_seeds": 1, "per_seed": 8, "backend": "mujoco", "processes": 2}},
    "eval_label": {"seed": 1, "job": {"num_seeds": 1, "per_seed": 4, "oversample": 10, "backend": "mujoco",
                                      "processes": 2}},
    "model": {"image_size": 32, "identity_dim": 32, "shape_widths": [8, 16, 16], "decoder_widths": [8, 8, 4],
              "state_widths": [8, 16, 16], "state_dim": 32, "local_widths": [8, 16], "local_dim": 16,
              "hidden_dim": 32, "num_samples": 16},
    "shape": {"steps": 6, "batch_size": 4, "eval_every": 3, "checkpoint_every": 3, "log_every": 3},
    "outcome": {"steps": 6, "batch_size": 8, "eval_every": 3, "checkpoint_every": 3, "log_every": 3},
    "baseline": {"steps": 6, "batch_size": 8, "eval_every": 3, "checkpoint_every": 3, "log_every": 3},
    "evaluate": {"elevations": [15.0, 30.0], "azimuths": 2, "shape_views": 2},
    "plan": {"repeats": 1, "max_steps": 2, "cem_population": 8, "cem_elites": 2},
    "gripper": {"max_opening": 0.09},  # not the standard hand: the recipe's hand goes everywhere
}


def test_builtin_recipes_load_and_match_the_model():
  assert {"quickstart", "vr_grasping_101"} <= set(builtin_recipes())
  for name in builtin_recipes():
    r = load_recipe(name)
    assert r.model.image_size == r.render.image_size
    assert r.label_job("eval_label").balanced and not r.label_job("label").balanced
    assert r.shape.stage == "shape" and r.outcome.stage == r.baseline.stage == "outcome"


def test_paper_recipe_is_the_paper_scale():
  r = load_recipe("data_gen/vr_grasping_101.toml")
  assert r.objects.set == "vr101" and r.model.image_size == 128
  job, held_out = r.label_job(), r.label_job("eval_label")
  assert held_out.per_seed == 100  # the paper's balanced sets: 100 grasps per seed, half successes
  for j in (job, held_out):  # one law, the appendix's, for training, validation and test
    assert j.pos_std == pytest.approx(0.05) and np.degrees(j.rot_std) == pytest.approx(20)
  n_train = 70 * r.render.scenes_per_object * job.num_seeds * job.per_seed
  assert n_train >= 10 * 150_000  # at least 10x the paper's training grasps
  assert r.seeds >= 3
  assert r.shape.steps * r.shape.batch_size == 1_600_000  # the paper's 400K x 4
  assert r.outcome.steps * r.outcome.batch_size == 800_000  # 200K x 4
  assert (r.plan.repeats, r.plan.max_steps, r.plan.num_directions) == (8, 20, 10)


def test_one_perturbation_law_unless_mixed_on_purpose():
  laws = {"perturbation": {"pos_std": 0.02, "rot_std": 0.17}}
  r = recipe_from_dict({**laws, "eval_label": {"job": {"pos_std": 0.02}}})  # the same law, said twice: fine
  assert r.perturbation_laws() == {"train": [0.02, 0.17], "validation": [0.02, 0.17], "test": [0.02, 0.17]}
  with pytest.raises(ValueError, match=r"\[eval_label\] job sets pos_std = 0.05 but \[perturbation\] pos_std is 0.02"):
    recipe_from_dict({**laws, "eval_label": {"job": {"pos_std": 0.05}}})
  r = recipe_from_dict({"perturbation": {"pos_std": 0.02, "rot_std": 0.17, "mixed": True},
                        "label": {"job": {"pos_std": 0.05, "rot_std": 0.35}}})
  assert r.perturbation_laws()["train"] == [0.05, 0.35] and r.perturbation_laws()["test"] == [0.02, 0.17]
  with pytest.raises(ValueError, match=r"\[perturbation\] pos_std must be a finite number"):
    recipe_from_dict({"perturbation": {"pos_std": float("nan")}})


def test_seeds_are_a_recipe_key_and_an_override():
  assert recipe_from_dict({}).seeds == 1
  raw: dict = {}
  apply_override(raw, "seeds=3")
  r = recipe_from_dict(raw)
  assert r.seeds == 3 and r.training("dggn", "outcome", 2).seed == r.outcome.seed + 2
  assert r.training("oracle", "outcome").true_geometry and not r.training("dggn", "outcome").true_geometry
  for bad in (0, -1, 2.5, True, "3"):
    with pytest.raises(ValueError, match="seeds .* must be an integer >= 1"):
      recipe_from_dict({"seeds": bad})


@pytest.mark.parametrize("raw, match", [
    ({"nonsense": {}}, "unknown sections"),
    ({"shape": {"stepz": 3}}, "unknown"),
    ({"label": {"job": {"per_seed": 0}}}, "per_seed"),
    ({"model": {"image_size": 64}}, "image_size"),
    ({"plan": {"planners": ["gradient"]}}, "planners"),
    ({"shape": {"stage": "outcome"}}, "stage"),
    ({"render": 3}, "table"),
    ({"label": {"trial": {"max_geom_pair": 4}}}, "unknown .label. trial settings keys"),
    ({"label": {"trial": {"max_geom_pairs": 0}}}, "max_geom_pairs"),
    ({"label": {"trial": {"piece_bins": [13]}}}, "piece_bins itself"),
    ({"gripper": {"max_openin": 0.1}}, "unknown .gripper. keys"),
    ({"gripper": {"max_opening": 0.3}}, "widen palm_size or narrow max_opening"),
    ({"gripper": {"finger_force": -1.0}}, "finger_force must be a positive"),
    ({"model": {"gripper": {"max_opening": 0.1}}}, "in the .gripper. section"),
    # a value of the wrong type is named with what it should be (`--set shape.steps=abc` is 'abc')
    ({"shape": {"steps": "abc"}}, r"\[shape\] steps: expected an integer, got 'abc'"),
    ({"shape": {"steps": 2.5}}, "steps: expected an integer"),
    ({"shape": {"steps": True}}, "steps: expected an integer"),
    ({"shape": {"time_budget_s": "soon"}}, "time_budget_s: expected a number or nothing"),
    ({"gripper": {"max_opening": "wide"}}, r"max_opening: expected a number, got 'wide'"),
    ({"plan": {"planners": "cem"}}, "planners: expected a list"),
    ({"model": {"dtype": 16}}, "dtype: expected a string"),
    # values the objects, render, evaluate and plan stages would refuse (or clip) after training
    ({"objects": {"set": "vr100"}}, r"set 'vr100' is not a standard set \(vr101, quickstart\).*\[objects\] path"),
    ({"render": {"scenes_per_object": 0}}, r"\[render\] scenes_per_object must be >= 1"),
    ({"render": {"backend": "opengl"}}, r"\[render\] backend must be 'mujoco' or 'mjx'"),
    ({"render": {"workers": -2}}, r"workers must be >= 0 \(0 = all cores\)"),
    ({"evaluate": {"elevations": [10.0, 30.0]}}, r"\[evaluate\] elevations: 10.0 is not an elevation of the camera rig.*15, 30, 45, 60"),
    ({"evaluate": {"elevations": []}}, r"\[evaluate\] elevations is empty"),
    ({"evaluate": {"azimuths": 9}}, r"azimuths must be <= 8"),
    ({"evaluate": {"azimuths": 0}}, r"azimuths must be >= 1"),
    ({"evaluate": {"shape_views": 0}}, r"shape_views must be >= 1"),
    ({"plan": {"repeats": 0}}, r"\[plan\] repeats must be >= 1"),
    ({"plan": {"elevation": 20.0}}, r"\[plan\] elevation: 20.0 is not an elevation"),
    ({"plan": {"planners": []}}, r"\[plan\] planners is empty"),
    ({"plan": {"cem_population": 4}}, r"\[plan\] cem: elites \(8\) must be <= population \(4\)"),
    ({"plan": {"num_directions": 0}}, r"\[plan\] random_directions: num_directions"),
    ({"plan": {"backend": "bullet"}}, r"\[plan\] backend must be \"\" \(\[eval_label\]'s\) or one of"),
])
def test_bad_recipes_fail_at_load_time(raw, match):
  with pytest.raises(ValueError, match=match):
    recipe_from_dict(raw, "bad.toml")


def test_plan_backend_defaults_to_the_eval_labels_and_keeps_older_plan_caches():
  """[plan] backend "" (the default) is left out of the plan section's hash, as it was taken before the
  field existed; another value changes the hash (the planning results are recomputed)."""
  import dataclasses
  import hashlib
  r = recipe_from_dict({}, "plain.toml")
  assert r.plan.backend == ""
  before = {k: v for k, v in dataclasses.asdict(r.plan).items() if k != "backend"}
  blob = json.dumps(before, sort_keys=True, default=str).encode()
  assert r.section_hash("plan") == hashlib.sha256(blob).hexdigest()[:16]
  c = recipe_from_dict({"plan": {"backend": "mujoco"}}, "c.toml")
  assert c.plan.backend == "mujoco" and c.section_hash("plan") != r.section_hash("plan")


def test_trial_settings_over_the_preset_and_old_workdirs_still_resume(tmp_path):
  from dggn_jax.sim.settings import LABEL_SETTINGS
  r = recipe_from_dict({"label": {"piece_bins": [13, 19], "trial": {"max_geom_pairs": 4, "max_plane_pairs": 2}}},
                       "caps.toml")
  assert r.trial_settings("label") == LABEL_SETTINGS.replace(piece_bins=(13, 19), max_geom_pairs=4, max_plane_pairs=2)
  assert r.trial_settings("eval_label") == LABEL_SETTINGS
  # a workdir whose recipe.json predates the [label] trial table resumes while the table is empty
  plain = recipe_from_dict({}, "plain.toml")
  pipeline.Pipeline(plain, tmp_path, progress=False)
  stored = json.loads((tmp_path / "recipe.json").read_text())
  del stored["label"]["trial"], stored["eval_label"]["trial"]
  (tmp_path / "recipe.json").write_text(json.dumps(stored))
  pipeline.Pipeline(plain, tmp_path, progress=False)
  with pytest.raises(ValueError, match="another \\[label\\] section"):
    pipeline.Pipeline(r, tmp_path, progress=False)


def test_the_gripper_section_is_one_hand_for_labels_plans_and_the_model(tmp_path):
  """[gripper] sets the hand the model draws (and the pipeline labels and plans with); the standard
  hand leaves the model's stored config and hash as they were; a workdir keeps its hand."""
  from dggn_jax.sim.gripper import GripperSpec
  plain = load_recipe("quickstart")
  assert plain.gripper == plain.model.hand == GripperSpec() and "gripper" not in plain.model.to_dict()
  wide = load_recipe("quickstart", ["gripper.max_opening=0.1", "gripper.finger_force=60.0"])
  assert wide.model.hand == wide.gripper == GripperSpec(max_opening=0.1, finger_force=60.0)
  assert wide.section_hash("model") != plain.section_hash("model")
  assert wide.model.shape_part() == plain.model.shape_part()  # the shape network does not see the hand
  assert changes_from_source(wide) == {"gripper.max_opening": (0.08, 0.1), "gripper.finger_force": (40.0, 60.0)}
  pipeline.Pipeline(plain, tmp_path, progress=False)
  with pytest.raises(ValueError, match="another \\[gripper\\] section"):
    pipeline.Pipeline(wide, tmp_path, progress=False)
  # a workdir whose recipe.json predates [gripper] resumes with the standard hand
  stored = json.loads((tmp_path / "recipe.json").read_text())
  del stored["gripper"], stored["model"]["gripper"]
  (tmp_path / "recipe.json").write_text(json.dumps(stored))
  pipeline.Pipeline(plain, tmp_path, progress=False)


def test_a_folder_of_other_files_is_refused_as_a_workdir_and_left_as_it_was(tmp_path, capsys):
  """Without recipe.json, a workdir may hold only what dggn writes (a `dggn render`/`label` workdir,
  hidden files); a folder of other files is refused before anything is written into it."""
  plain = recipe_from_dict({}, "plain.toml")
  made_by_dggn = tmp_path / "w"
  (made_by_dggn / "renders").mkdir(parents=True)
  (made_by_dggn / "scenes.json").write_text("[]")
  (made_by_dggn / ".DS_Store").write_text("")
  pipeline.Pipeline(plain, made_by_dggn, progress=False)
  assert (made_by_dggn / "recipe.json").exists()
  project = tmp_path / "project"
  project.mkdir()
  for name in ("paper.tex", "results", "a", "b", "c", "d", "e"):
    (project / name).write_text("mine")
  before = sorted(p.name for p in project.iterdir())
  with pytest.raises(ValueError, match=r"not a dggn workdir \(no recipe.json\) and holds other files "
                                       r"\(a, b, c, d, e and 1 more\).*new or empty --workdir"):
    pipeline.Pipeline(plain, project, progress=False)
  recipe = tmp_path / "plain.toml"
  recipe.write_text('name = "plain"\n[objects]\nset = "quickstart"\n')
  assert dggn(["reproduce", "--recipe", str(recipe), "--workdir", str(project), "--no-progress"]) == 2
  assert "not a dggn workdir" in capsys.readouterr().err
  assert sorted(p.name for p in project.iterdir()) == before and (project / "results").read_text() == "mine"


def test_overrides():
  raw = {}
  apply_override(raw, "shape.steps=12")
  apply_override(raw, "model.projector_impl=pallas")
  apply_override(raw, "label.job.backend='mujoco'")
  assert raw == {"shape": {"steps": 12}, "model": {"projector_impl": "pallas"},
                 "label": {"job": {"backend": "mujoco"}}}
  with pytest.raises(ValueError, match="SECTION.KEY=VALUE"):
    apply_override(raw, "steps=3")
  with pytest.raises(FileNotFoundError, match="quickstart"):
    load_recipe("no_such_recipe")


def test_changes_from_source_lists_what_set_changed(tmp_path):
  """The report's 'changed from the recipe file' table: exactly the --set keys, old and new."""
  assert changes_from_source(load_recipe("quickstart")) == {}
  r = load_recipe("quickstart", ["shape.steps=12", "label.job.backend='mjx'", "plan.repeats=2"])
  assert changes_from_source(r) == {"shape.steps": (250, 12), "label.job.backend": ("mujoco", "mjx")}
  path = tmp_path / "r.toml"
  path.write_text('name = "r"\n[objects]\nset = "quickstart"\n')
  moved = load_recipe(path)
  path.unlink()
  assert changes_from_source(moved) is None  # the file is gone: say so, do not guess


@pytest.mark.slow
def test_tiny_pipeline_end_to_end(tmp_path, capsys):
  recipe = tmp_path / "tiny.toml"
  recipe.write_text(_toml(TINY))
  work = tmp_path / "w"
  assert dggn(["reproduce", "--recipe", str(recipe), "--workdir", str(work), "--no-progress"]) == 0
  stages = json.loads((work / "stages.json").read_text())
  assert set(stages) == set(pipeline.STAGES)
  from dggn_jax.versions import host_line, versions_line
  assert all(r["host"] == host_line() and r["packages"] == versions_line() for r in stages.values())
  # The run's top level is what the layout names (what a reused workdir may hold), all of it.
  from dggn_jax import layout
  wrote = {p.name for p in work.iterdir()}
  assert wrote <= layout.ENTRIES and layout.ENTRIES - {"xla_cache"} <= wrote, wrote ^ layout.ENTRIES
  from dggn_jax.data.shards import read_shard
  for shard in [*(work / "labels").glob("shard_*.npz"), *(work / "labels_eval").glob("shard_*.npz")]:
    assert read_shard(shard)[1]["gripper"]["max_opening"] == 0.09, shard
  # Labels made with another hand than the recipe's (here: the same workdir, recipe.json gone, the
  # standard hand asked for) are not trained or evaluated on.
  moved = tmp_path / "moved"
  moved.mkdir()
  for part in ("scenes.json", "labels", "labels_eval"):
    (moved / part).symlink_to(work / part)
  standard = pipeline.Pipeline(recipe_from_dict({k: v for k, v in TINY.items() if k != "gripper"}), moved,
                               progress=False)
  for load in (standard.stage_data, standard.test_data):
    with pytest.raises(ValueError, match="max_opening 0.09 \\(labels\\) vs 0.08 \\(recipe\\)"):
      load()
  # The validation set is built exactly like the test set: the val scenes' balanced sets, labelled by
  # the same job into labels_eval, half successes per seed; training grasps come from the train scenes only.
  from dggn_jax.scenes import load_scenes as _scenes
  split_of = {sc.scene_id: sc.split for sc in _scenes(work / "scenes.json")}
  eval_metas = [read_shard(p)[1] for p in (work / "labels_eval").glob("shard_*.npz")]
  metas = {split_of[m["scene_id"]]: m for m in eval_metas}
  assert set(metas) == {"val", "test"} and metas["val"]["job"] == metas["test"]["job"]
  assert metas["val"]["job"]["balanced"] and metas["val"]["seed"] == metas["test"]["seed"]
  assert {split_of[read_shard(p)[1]["scene_id"]] for p in (work / "labels").glob("shard_*.npz")} == {"train"}
  data = pipeline.Pipeline(load_recipe(recipe), work, progress=False).stage_data()
  val_scene = set(np.asarray(data.val_grasps.scene).tolist())
  assert val_scene <= set(data.val_scenes.tolist()) and not val_scene & set(data.train_scenes.tolist())
  assert float(np.mean(np.asarray(data.val_grasps.label))) == 0.5  # balanced, as the test sets
  n_val = sum(int(m["counts"]["grasps"]) for m in eval_metas if split_of[m["scene_id"]] == "val")
  assert len(data.val_grasps.label) == n_val > 0
  ev = json.loads((work / "results" / "evaluation.json").read_text())
  assert set(ev["outcome"]) == {"dggn", "baseline", "oracle"} and ev["seeds"] == 1
  assert json.loads((work / "report" / "headline.json").read_text())["perturbation"]["test"] == [0.01, 0.0873]
  for model in ("dggn", "baseline"):
    for el in ("15.0", "30.0"):
      row = ev["outcome"][model][el]
      assert 0 <= row["all"] <= 100 and set(row) - {"all"} <= set(ev["eval_grasps"])
  assert 0 <= ev["shape"]["test"]["voxel_iou"] <= 1
  # The experiments' entry to the shape scores is the evaluate stage's own.
  pipe = pipeline.Pipeline(load_recipe(recipe), work, progress=False)
  again = pipe.shape_quality()
  for split in ("test", "train"):
    assert again[split]["voxel_iou"] == pytest.approx(ev["shape"][split]["voxel_iou"], abs=1e-6)
    assert again[split]["views"] == ev["shape"][split]["views"]
  # `dggn train` on this workdir continues the pipeline's networks: the recipe's [model] and
  # training section (flags over them); without recipe.json, the standard model at the renders' size.
  assert render_size(work) == 32  # read before the renders load, from one scene's file
  model, train = configs_for(_train_args("--workdir", str(work), "--stage", "outcome", "--model", "baseline",
                                         "--steps", "9"), render_size(work))
  assert model == pipe.model_config("baseline") and train == dataclasses.replace(pipe.recipe.baseline, steps=9)
  bare = tmp_path / "bare"  # labels alone, as `dggn label` leaves them
  bare.mkdir()
  (bare / "labels").symlink_to(work / "labels")
  # (the standard model halves its images 6 times: 32 px renders are refused, with what to render)
  with pytest.raises(ValueError, match="image_size 32 must be a multiple of 64"):
    configs_for(_train_args("--workdir", str(bare), "--stage", "outcome", "--joint"), 32)
  model, train = configs_for(_train_args("--workdir", str(bare), "--stage", "outcome", "--joint"), 128)
  assert (model.image_size, model.shape_widths, model.hand.max_opening) == (128, ModelConfig().shape_widths, 0.09)
  assert train == TrainConfig(stage="outcome", freeze_shape=False)
  with pytest.raises(ValueError, match="renders in .* are 32 px but the model expects 64 px; give --image-size 32"):
    configs_for(_train_args("--workdir", str(bare), "--stage", "shape", "--image-size", "64"), 32)
  # DGGN's outcome stage without a shape run is refused before any data load, with the step to take.
  assert pipe.checkpoint_step("dggn", "shape") == 6 and pipe.checkpoint_step("dggn", "outcome") == 6
  untrained = tmp_path / "untrained"  # the data, no train/
  untrained.mkdir()
  for part in ("scenes.json", "renders", "labels", "recipe.json"):
    (untrained / part).symlink_to(work / part)
  with pytest.raises(FileNotFoundError, match="no pre-trained shape network in .*untrained/train/dggn-shape; "
                                              "run `dggn train --workdir .* --stage shape` first"):
    train_cli.main(_train_args("--workdir", str(untrained), "--stage", "outcome", "--model", "dggn"))
  assert not (untrained / "train").exists()
  plan = json.loads((work / "results" / "planning.json").read_text())
  assert set(plan["tables"]) == {"random_directions", "cem"} and plan["backend"] == "mujoco"  # [eval_label]'s
  assert plan["tables"]["cem"]["dggn"]["searches"] == plan["searches"] > 0
  # Every key of a planning row is a category or one of NOT_CATEGORIES (the tables' column rule).
  from dggn_jax.objects.asset import NOT_CATEGORIES
  from dggn_jax.scenes import load_scenes
  cats = {s.category for s in load_scenes(work / "scenes.json")}
  for t in plan["tables"].values():
    assert set(t["dggn"]) - set(NOT_CATEGORIES) <= cats and {"all", "searches", "seconds"} <= set(t["dggn"])
  report = (work / "report" / "report.md").read_text()
  assert "Table I" in report and "Table II" in report and "Table III" in report
  assert "executed step by step in the labelling trial (on C MuJoCo)" in report
  from dggn_jax.versions import package_version
  assert f"mujoco {package_version('mujoco')}, mujoco-mjx {package_version('mujoco-mjx')}" in report
  assert f"Host: {host_line()}." in report and "on another machine" not in report
  for png in ("accuracy.png", "shapes.png", "local_views.png", "planning_trajectories.png", "training.png"):
    assert (work / "report" / png).stat().st_size > 1000, png
  # A re-run resumes: nothing is relabelled or retrained, evaluation and planning come from cache.
  capsys.readouterr()
  assert dggn(["reproduce", "--recipe", str(recipe), "--workdir", str(work), "--no-progress",
               "--stages", "label", "evaluate", "plan"]) == 0
  out = capsys.readouterr().out
  assert out.count('"cached": true') == 2
  # Another data recipe in the same workdir is refused, with the section named.
  other = dict(TINY, render=dict(TINY["render"], scenes_per_object=2))
  recipe.write_text(_toml(other))
  assert dggn(["reproduce", "--recipe", str(recipe), "--workdir", str(work), "--stages", "render"]) == 2
  assert "[render]" in capsys.readouterr().err


def _train_args(*argv):
  import argparse
  from dggn_jax.train import cli as train_cli
  p = argparse.ArgumentParser()
  train_cli.register(p.add_subparsers())
  return p.parse_args(["train", *argv])


def _toml(d: dict) -> str:
  def val(v):
    if isinstance(v, str):
      return json.dumps(v)
    if isinstance(v, bool):
      return "true" if v else "false"
    if isinstance(v, (list, tuple)):
      return "[" + ", ".join(val(x) for x in v) + "]"
    if isinstance(v, dict):
      return "{ " + ", ".join(f"{k} = {val(x)}" for k, x in v.items()) + " }"
    return repr(v)
  lines = [f"{k} = {val(d[k])}" for k in ("name", "seeds") if k in d]
  for section, body in d.items():
    if section in ("name", "seeds"):
      continue
    lines.append(f"[{section}]")
    lines += [f"{k} = {val(v)}" for k, v in body.items()]
  return "\n".join(lines) + "\n"


@pytest.mark.slow
def test_with_overlap_the_networks_and_later_programs_are_made_ahead(tmp_path, monkeypatch, cache_misses):
  """--overlap on (what a GPU beside C MuJoCo labels gets): the networks are initialised in a thread
  during the data stages and handed to their stages; from the shape network's first step on, the
  outcome stages' programs and evaluate's scoring programs compile into the persistent cache in
  another, and the stages load them."""
  import threading

  import jax
  from jax._src import monitoring
  from dggn_jax import evaluate
  jax.clear_caches()  # programs an earlier test of this process compiled would hide what is measured
  evaluate._JITTED.clear()
  recipe = tmp_path / "tiny.toml"
  recipe.write_text(_toml({**TINY, "evaluate": {**TINY["evaluate"], "oracle": False}}))  # (its own test)
  work = tmp_path / "w"
  stages = ["objects", "render", "label", "eval_label", "train_shape", "train_dggn", "train_baseline",
            "evaluate"]
  # The scoring programs' XLA compiles, by thread (evaluate's compile seconds alone are no proof:
  # under load its other programs' tracing can outlast the precompile's whole compile).
  evaluating, compiles = [], []

  def on_duration(event, duration, fun_name=None, **_):
    if event == "/jax/core/compile/backend_compile_duration" and fun_name == "jit(grouped_scores)":
      compiles.append("evaluate" if threading.get_ident() in evaluating else
                      threading.current_thread().name)

  stage_evaluate = pipeline.Pipeline.stage_evaluate

  def watched(self):
    evaluating.append(threading.get_ident())
    try:
      return stage_evaluate(self)
    finally:
      evaluating.clear()

  monkeypatch.setattr(pipeline.Pipeline, "stage_evaluate", watched)
  jax.monitoring.register_event_duration_secs_listener(on_duration)
  try:
    assert dggn(["reproduce", "--recipe", str(recipe), "--workdir", str(work), "--no-progress",
                 "--overlap", "on", "--stages", *stages]) == 0
  finally:
    monitoring.unregister_event_duration_listener(on_duration)
  rec = json.loads((work / "stages.json").read_text())
  assert rec["train_shape"]["beside"] == ["label", "eval_label"]
  assert all(rec[s]["initialised_ahead_s"] >= 0 for s in ("train_shape", "train_dggn", "train_baseline"))
  ahead = rec["evaluate"]["precompiled"]
  assert "error" not in ahead and ahead["programs"] == 3  # one call shape, both models; shape quality
  assert ahead["compile_s"] > 0  # (the persistent cache is the new workdir's: it compiled)
  assert len(compiles) == 2 and "evaluate" not in compiles, compiles  # made ahead only
  for stage in ("train_dggn", "train_baseline"):
    assert "error" not in rec[stage]["precompiled"] and rec[stage]["precompiled"]["programs"] == 3
  # the threads that compiled a train step / the shape quality (persistent-cache misses)
  missed = {name: [t for n, t in cache_misses if n == name] for name in ("jit_step", "jit_run")}
  # the shape network's step in its own thread (beside the labelling), the outcome networks' ahead
  assert sorted(missed["jit_step"]) == ["dggn-precompile", "dggn-precompile", "dggn-train_shape"], missed
  assert missed["jit_run"] == ["dggn-precompile"], missed  # evaluate's shape quality, ahead


def test_report_says_why_a_category_is_not_in_the_tables():
  from dggn_jax.report import absent_categories_markdown

  def meta(cat, seeds, drawn):
    return {"object": {"category": cat}, "job": {"per_seed": 100},
            "counts": {"seeds_found": seeds, "drawn": drawn, "grasps": 0}}

  metas = [meta("plate", 0, 0), meta("plate", 0, 0), meta("cup", 3, 600), meta("teapot", 2, 1200),
           meta("teapot", 1, 400)]
  lines = absent_categories_markdown(metas, {"cup": 300, "plate": 0, "teapot": 0})
  text = " ".join(lines)
  assert "cup" not in text  # it has balanced grasps: in the tables
  assert "**plate**: the seed sampler found no verified seed grasp on its 2 test scenes" in text
  assert ("**teapot**: none of its 3 seed grasps on 2 test scenes got a balanced set of 50 successes and "
          "50 failures (1,600 perturbed grasps simulated)") in text
  assert text.index("plate") < text.index("teapot")  # the paper's category order
  assert absent_categories_markdown(metas[2:3], {"cup": 300}) == []


def test_report_names_the_stages_that_finished_on_another_machine_or_with_other_packages():
  from dggn_jax.report import provenance_markdown
  from dggn_jax.versions import host_line, versions_line
  here = {"host": host_line(), "packages": versions_line()}
  stages = {"train_shape": {"finished": "t", "host": "Some GPU box, 16 CPUs, x86_64",
                            "packages": here["packages"]},
            "render": {"finished": "t", **here},
            "label": {"finished": "t", "host": here["host"], "packages": "Python 3.12.3, jax 0.11.2"},
            "objects": {"finished": "t"},  # a record from before hosts were recorded
            "evaluate": {"calls": [], "host": "elsewhere"}}  # never finished: not a result
  text = "\n".join(provenance_markdown(stages, here["host"], here["packages"]))
  assert "- `label` finished with Python 3.12.3, jax 0.11.2." in text
  assert "- `train_shape` finished on Some GPU box, 16 CPUs, x86_64." in text
  assert text.index("`label`") < text.index("`train_shape`")  # in stage order
  assert "render" not in text and "objects" not in text and "evaluate" not in text
  assert provenance_markdown({"render": {"finished": "t", **here}, "objects": {"finished": "t"}},
                             here["host"], here["packages"]) == []
  # the data section lists a stage's own counts, not the record's bookkeeping
  from dggn_jax.report import _data_section
  data = "\n".join(_data_section({"objects": {"finished": "t", "seconds": 0.2,
                                  "calls": [], "objects": 21, **here}}))
  assert "* objects: objects 21" in data and "host" not in data and "packages" not in data


def test_a_stage_record_adds_exactly_the_bookkeeping_keys_the_report_leaves_out(tmp_path):
  pipe = pipeline.Pipeline(load_recipe("quickstart"), tmp_path / "w", progress=False)
  pipe._record("objects", 1.5, {"objects": 21})
  rec = json.loads((tmp_path / "w" / "stages.json").read_text())["objects"]
  assert set(rec) == {"objects", *pipeline.RECORD_KEYS}


def _stub_stages(pipe, monkeypatch, events, fail=None, seconds=0.3):
  """Every stage a stub that logs (stage, "start" / "end", thread name); ``fail``: that one raises.
  A training stub stops early when the pipeline asks it to, as train_stage does."""
  import threading
  import time as time_lib

  def make(name):
    def stage():
      events.append((name, "start", threading.current_thread().name))
      t_end = time_lib.perf_counter() + (seconds * 6 if name == "train_shape" else seconds)
      while time_lib.perf_counter() < t_end:
        if name == fail:
          raise RuntimeError(f"{name} broke")
        if name.startswith("train_") and pipe._stop.is_set():
          events.append((name, "stopped", threading.current_thread().name))
          raise KeyboardInterrupt("stopped")
        time_lib.sleep(0.01)
      events.append((name, "end", threading.current_thread().name))
      return {"stub": name}
    return stage

  for name in pipeline.STAGES:
    monkeypatch.setattr(pipe, f"stage_{name}", make(name), raising=False)
  monkeypatch.setattr(pipe, "_start_prebuild", lambda order: None)  # the stubs train no network


def test_the_shape_network_trains_beside_the_labelling_and_the_rest_waits_for_it(tmp_path, monkeypatch):
  pipe = pipeline.Pipeline(load_recipe("quickstart"), tmp_path / "w", progress=False, overlap=True)
  events = []
  _stub_stages(pipe, monkeypatch, events)
  times = pipe.run(pipeline.STAGES)
  assert set(times) == set(pipeline.STAGES)
  at = {(n, what): i for i, (n, what, _) in enumerate(events)}
  thread = {n: t for n, what, t in events if what == "start"}
  assert thread["train_shape"] != thread["label"] == thread["train_dggn"]
  assert at["render", "end"] < at["train_shape", "start"] < at["label", "end"]  # beside the labelling
  assert at["train_shape", "end"] < at["train_dggn", "start"]  # DGGN needs the shape network
  assert at["eval_label", "end"] < at["train_shape", "end"]  # (the stub trains longer than both)
  rec = json.loads((tmp_path / "w" / "stages.json").read_text())
  assert rec["train_shape"]["beside"] == ["label", "eval_label"] and "beside" not in rec["label"]
  md = report.times_markdown(rec)
  assert "| train_shape (beside label, eval_label) |" in md and "exceeds the wall time" in md
  # Without overlap (the default), one stage after the other in the main thread.
  seq = pipeline.Pipeline(load_recipe("quickstart"), tmp_path / "s", progress=False)
  events.clear()
  _stub_stages(seq, monkeypatch, events, seconds=0.01)
  seq.run(pipeline.STAGES)
  assert [n for n, what, _ in events if what == "start"] == list(pipeline.STAGES)
  assert len({t for _, _, t in events}) == 1


@pytest.mark.parametrize("fail", ["label", "train_shape"])
def test_a_failure_beside_the_shape_training_stops_it_and_is_raised(tmp_path, monkeypatch, fail):
  pipe = pipeline.Pipeline(load_recipe("quickstart"), tmp_path / "w", progress=False, overlap=True)
  events = []
  _stub_stages(pipe, monkeypatch, events, fail=fail)
  with pytest.raises(RuntimeError, match=f"{fail} broke"):
    pipe.run(pipeline.STAGES)
  names = {(n, what) for n, what, _ in events}
  assert ("train_dggn", "start") not in names
  assert ("eval_label", "start") not in names  # a failure beside the labelling ends it at the next stage
  rec = json.loads((tmp_path / "w" / "stages.json").read_text())
  assert rec[fail]["calls"][-1]["completed"] is False
  if fail == "label":  # the training beside it was asked to stop, checkpointed, and said so
    assert ("train_shape", "stopped") in names and rec["train_shape"]["calls"][-1]["completed"] is False
  # The same pipeline runs again normally: the stop request of the failed run is not left behind.
  events.clear()
  _stub_stages(pipe, monkeypatch, events, seconds=0.01)
  pipe.run(["train_shape", "train_dggn"])
  assert ("train_dggn", "end") in {(n, what) for n, what, _ in events}


_STUCK = """
import sys, time
from dggn_jax import pipeline
from dggn_jax.recipe import load_recipe
pipeline.JOIN_S = 0.5
pipe = pipeline.Pipeline(load_recipe("quickstart"), sys.argv[1], progress=False, overlap=True)
def stuck():  # compiling: deaf to the stop request for longer than JOIN_S
  time.sleep(30)
def interrupted():
  time.sleep(0.2)
  raise KeyboardInterrupt("signal 15")
for name in pipeline.STAGES:
  setattr(pipe, f"stage_{name}", lambda: {})
pipe._start_prebuild = lambda order: None
pipe.stage_train_shape, pipe.stage_label = stuck, interrupted
pipe.run(pipeline.STAGES)
"""


def test_an_interrupt_leaves_at_once_when_the_training_beside_it_cannot_stop(tmp_path):
  """Python aborts at exit with JAX at work in a thread: after JOIN_S the process leaves (130)."""
  import subprocess
  import sys
  import time as time_lib
  t0 = time_lib.perf_counter()
  done = subprocess.run([sys.executable, "-c", _STUCK, str(tmp_path / "w")], capture_output=True, text=True,
                        timeout=60)
  assert done.returncode == 130, done.stderr[-2000:]
  assert time_lib.perf_counter() - t0 < 25
  assert "train_shape did not stop within 0.5 s" in done.stderr
  rec = json.loads((tmp_path / "w" / "stages.json").read_text())
  assert rec["label"]["calls"][-1]["completed"] is False


def test_networks_initialised_ahead_are_those_a_stage_would_build_and_handed_out_once(tmp_path):
  from dggn_jax.models import build
  import jax
  pipe = pipeline.Pipeline(load_recipe("quickstart"), tmp_path, progress=False, overlap=True)
  pipe._start_prebuild(["objects", "train_baseline"])
  (graphdef, params), seconds = pipe._take_prebuilt("baseline", "outcome")
  assert seconds >= 0
  want_g, want = build(pipe.model_config("baseline"), pipe.recipe.training("baseline", "outcome").seed)
  assert graphdef == want_g
  for a, b in zip(jax.tree.leaves(params), jax.tree.leaves(want), strict=True):
    np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
  assert pipe._take_prebuilt("baseline", "outcome") == (None, None)  # once: training donates its buffers
  assert pipe._take_prebuilt("dggn", "shape") == (None, None)  # not asked for


def test_overlap_pays_only_for_c_labelling_with_an_accelerator(monkeypatch):
  import jax
  c = ['label.job.backend="mujoco"', 'eval_label.job.backend="mujoco"']
  c_labels = load_recipe("quickstart", c)
  mjx_labels = load_recipe("quickstart", c + ['label.job.backend="mjx"'])
  monkeypatch.setattr(jax, "default_backend", lambda: "gpu")
  assert pipeline.overlap_pays(c_labels) and not pipeline.overlap_pays(mjx_labels)
  monkeypatch.setattr(jax, "default_backend", lambda: "cpu")
  assert not pipeline.overlap_pays(c_labels)


@pytest.mark.parametrize("backend", ["mujoco", "mjx", "warp"])
def test_ahead_work_waits_for_labelling_on_the_accelerator(tmp_path, monkeypatch, backend):
  """--overlap auto with a GPU: with C MuJoCo labels the shape network trains beside the labelling;
  with GPU labels it does not (MuJoCo Warp's graph captures fail a launch beside them). The ahead
  work runs with either: the networks' initialisers start with the pipeline beside C MuJoCo
  labelling only (beside GPU labelling or a training's start measured slower on an H100); the
  later stages' programs compile from the shape network's first step on (which the stub here has
  not: then from the first outcome stage on)."""
  import jax
  monkeypatch.setenv("XLA_PYTHON_CLIENT_PREALLOCATE", "false")  # what a Warp recipe's pipeline sets
  recipe = load_recipe("quickstart", [f'label.job.backend="{backend}"', f'eval_label.job.backend="{backend}"'])
  monkeypatch.setattr(jax, "default_backend", lambda: "gpu")
  beside, ahead = pipeline.overlap_modes(recipe, "auto")
  assert (beside, ahead) == (backend == "mujoco", True)
  assert pipeline.overlap_modes(recipe, "off") == (False, False) and pipeline.overlap_modes(recipe, "on") == (True, True)
  with pytest.raises(ValueError, match="auto, on or off"):
    pipeline.overlap_modes(recipe, "yes")
  pipe = pipeline.Pipeline(recipe, tmp_path / "w", progress=False, overlap=beside, ahead=True)
  events = []
  _stub_stages(pipe, monkeypatch, events, seconds=0.01)
  monkeypatch.setattr(pipe, "_start_prebuild", lambda order: events.append(("prebuild", "start", tuple(order))))
  monkeypatch.setattr(pipe, "_start_precompile", lambda order: events.append(("precompile", "start", tuple(order))))
  pipe.run(pipeline.STAGES)
  starts = [n for n, what, _ in events if what == "start"]
  if backend == "mujoco":  # (train_shape beside: it starts before the labelling ends)
    assert starts.count("prebuild") == 1 and starts.index("prebuild") == 0
    assert next(e for e in events if e[0] == "prebuild")[2] == pipeline.STAGES
  else:
    assert "prebuild" not in starts
  assert starts.index("train_shape") < starts.index("precompile") < starts.index("train_dggn")
  assert next(e for e in events if e[0] == "precompile")[2] == pipeline.STAGES
  # Nothing ahead with "off", nor on a CPU-only machine with "auto".
  monkeypatch.setattr(jax, "default_backend", lambda: "cpu")
  assert pipeline.overlap_modes(recipe, "auto") == (False, False)


def test_a_report_of_a_workdir_where_nothing_has_run_is_refused(tmp_path):
  pipe = pipeline.Pipeline(load_recipe("quickstart"), tmp_path / "w", progress=False)
  with pytest.raises(ValueError, match="nothing to report in .*no stage has finished"):
    pipe.run(["report"])
  assert not (tmp_path / "w" / "report").exists()


def test_networks_of_a_workdir_where_nothing_was_trained_are_absent_not_guessed(tmp_path):
  pipe = pipeline.Pipeline(load_recipe("quickstart"), tmp_path / "w", progress=False)
  assert pipe.checkpoint_step("dggn", "shape") is None and pipe.checkpoint_step("baseline", "outcome") is None
  with pytest.raises(FileNotFoundError, match="no trained dggn outcome network in .*train/dggn-outcome; "
                                              "run the train_ stages first"):
    pipe.params("dggn", "outcome")
  assert not (tmp_path / "w" / "train").exists()


def test_an_object_set_without_a_split_is_refused_before_rendering(tmp_path):
  """A set of one's own meshes must have train, val and test objects; the objects stage says which is
  missing (and how to add it) instead of the training stage failing after rendering and labelling."""
  import trimesh
  from dggn_jax.objects.importer import import_meshes
  mesh = tmp_path / "carton.stl"
  trimesh.creation.box((0.05, 0.07, 0.10)).export(mesh)
  own = tmp_path / "own"
  import_meshes(own, [mesh], "soap_box", split="train")
  import_meshes(own, [mesh], "soap_box", names=["carton_test"])
  recipe = recipe_from_dict({"name": "own", "objects": {"path": str(own)}}, "own")
  pipe = pipeline.Pipeline(recipe, tmp_path / "work", progress=False)
  with pytest.raises(ValueError, match=r"has no val objects: .*--split val"):
    pipe.run(["objects"])
  import_meshes(own, [mesh], "soap_box", names=["carton_val"], split="val")
  assert pipe.stage_objects() == {"objects": 3, "generated": False}


@pytest.mark.parametrize("size", [33, 8, 96])
def test_an_image_size_the_encoders_cannot_take_is_refused_at_load(size):
  # (before: 33 rendered every scene, then failed in JAX with a shape error; 8 failed after rendering)
  raw = {"render": {"image_size": size}, "model": {"image_size": size}}
  with pytest.raises(ValueError, match=rf"\[model\]: image_size {size} must be a multiple of 64"):
    recipe_from_dict(raw)
  assert recipe_from_dict({"render": {"image_size": 64}, "model": {"image_size": 64}}).model.image_size == 64


def test_a_bad_training_value_names_its_section():
  with pytest.raises(ValueError, match=r"^\[shape\]: steps must be >= 1, got -5$"):
    recipe_from_dict({"shape": {"steps": -5}})
  with pytest.raises(ValueError, match=r"^\[baseline\]: learning_rate must be positive"):
    recipe_from_dict({"baseline": {"learning_rate": -1.0}})
