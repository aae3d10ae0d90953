"""The MJX-Warp trial (``dggn_jax.sim.warp``) against C MuJoCo: same model, same labels.

Runs on Warp's CPU device (warp-lang installed by the ``warp`` extra); skipped without warp-lang.
"""

import dataclasses

import numpy as np
import pytest

pytest.importorskip("warp")

from dggn_jax.sim.warp import WarpLabeller  # noqa: E402

from test_sim import MIN_AGREEMENT, box_trials  # noqa: E402,F401 (a fixture: the box set, C and MJX-JAX labels)

BATCH = 12  # not a divisor of the set: every phase's last batch is padded


@pytest.fixture(scope="module")
def warp_labels(box_trials):
  tm, actions, _, ref = box_trials
  full = WarpLabeller(tm, BATCH)
  # Batches of at most 16, remainders in 4, 8 or 16: every program size and the padding rule run.
  early = WarpLabeller(dataclasses.replace(tm, settings=tm.settings.replace(early_exit=True)), 16, min_batch=4)
  return tm, actions, ref, full(actions), full.log[-1], early(actions), early.log[-1]


def test_warp_trial_agrees_with_c_mujoco(warp_labels):
  tm, actions, ref, got, log, _, _ = warp_labels
  assert log["simulated"] == {"placement": len(actions), "close": len(actions), "lift": len(actions)}
  np.testing.assert_array_equal(got["in_collision"], ref["in_collision"])
  finite = np.isfinite(actions).all(axis=1)
  assert not got["valid"][~finite].any() and got["valid"][finite].mean() >= MIN_AGREEMENT
  assert not got["success"][~got["valid"]].any() and not got["success"][got["in_collision"]].any()
  assert np.mean(got["success"] == ref["success"]) >= MIN_AGREEMENT
  assert got["success"][0] and not got["success"][1]  # the centred top grasp holds; 20 cm away fails
  lifted = ref["success"] & got["success"]
  np.testing.assert_allclose(got["object_rise"][lifted], ref["object_rise"][lifted], atol=0.01)


def test_warp_early_exit_keeps_the_labels_and_simulates_less(warp_labels):
  tm, actions, _, full, _, early, log = warp_labels
  for k in ("success", "in_collision"):
    np.testing.assert_array_equal(early[k], full[k])
  sim, batched = log["simulated"], log["batched"]
  assert sim["placement"] == len(actions) > sim["close"] > sim["lift"] > 0
  for phase, n in sim.items():  # a remainder runs in the smallest batch that holds it
    assert n <= batched[phase] <= 2 * n + 4, (phase, n, batched[phase])
  assert batched["lift"] < 16 or sim["lift"] > 8
  assert log["peak_contacts"] <= log["pool_slots"]


def test_warp_labeller_checks_input_and_room(box_trials):
  tm, actions, _, _ = box_trials
  lab = WarpLabeller(tm, 4, contacts_per_grasp=1)
  with pytest.raises(ValueError, match=r"\(N, 6\)"):
    lab(actions[:, :5])
  deep = np.tile(np.array([[0.0, 0.0, 0.03, np.pi, 0.0, 0.0]], np.float32), (4, 1))  # into box and table
  with pytest.raises(RuntimeError, match=r"\d+ contacts for 4 pool slots"):
    lab(deep)
  with pytest.raises(RuntimeError, match=r"\d+ constraint rows in one grasp for rows_per_grasp 8"):
    WarpLabeller(tm, 4, rows_per_grasp=8)(deep)
  with pytest.raises(ValueError, match="must be >= 1"):
    WarpLabeller(tm, 0)


def test_closing_a_labeller_frees_the_captured_graphs_and_it_labels_again(box_trials, monkeypatch):
  """``close`` drops the graphs and staging buffers that Warp's FFI calls keep (on a GPU in mode
  WARP_STAGED a few GB per compiled program at batch 16384, which ran an H100 out of memory over
  six objects), except in graph mode JAX, whose captures keep XLA's kernels loaded; the labeller
  captures anew when called again, with the same labels."""
  from warp._src.jax import ffi as wffi
  from dggn_jax.sim.warp import release_warp_graphs
  tm, actions, _, _ = box_trials
  with WarpLabeller(tm, BATCH) as lab:
    first = lab(actions[:BATCH])
    fns = [fn for fn in wffi._FFI_CALLABLE_REGISTRY.values() if fn.call_descriptors]
    assert len(fns) >= 2, "MJX-Warp's calls no longer go through Warp's FFI callables: release_warp_graphs frees nothing"
    # What a GPU capture leaves behind (this CPU captures nothing; MJX picks graph mode JAX here):
    # all callables but the last as in mode WARP_STAGED, each descriptor holding a graph and buffers.
    for i, fn in enumerate(fns):
      if i < len(fns) - 1:
        monkeypatch.setattr(fn, "graph_mode", wffi.JaxCallableGraphMode.WARP_STAGED)
      for d in fn.call_descriptors.values():
        monkeypatch.setattr(d, "capture", object())
        monkeypatch.setattr(d, "input_staging_arrays", [object()])
        monkeypatch.setattr(d, "output_staging_arrays", [object()])
  for fn in fns[:-1]:
    assert all(d.capture is None and d.input_staging_arrays is None and d.output_staging_arrays is None
               for d in fn.call_descriptors.values())
  assert all(d.capture is not None for d in fns[-1].call_descriptors.values())  # mode JAX: kept
  assert release_warp_graphs() == 0  # nothing left to free
  monkeypatch.undo()  # the real modes (and no fake captures) for the labelling below
  again = lab(actions[:BATCH])
  for k in ("success", "in_collision", "valid"):
    np.testing.assert_array_equal(again[k], first[k])


def test_overlap_is_refused_with_warp_labels_on_a_gpu(tmp_path, monkeypatch):
  """Training beside MuJoCo Warp labelling on one GPU fails mid-run (Warp's graph captures and the
  training's launches share XLA's stream); the pipeline says so before any stage runs."""
  import jax
  from dggn_jax import pipeline
  from dggn_jax.recipe import load_recipe
  monkeypatch.setenv("XLA_PYTHON_CLIENT_PREALLOCATE", "false")  # what the pipeline would set
  recipe = load_recipe("quickstart", ['label.job.backend="warp"'])
  pipe = pipeline.Pipeline(recipe, tmp_path / "w", progress=False, overlap=True)
  monkeypatch.setattr(jax, "default_backend", lambda: "gpu")
  with pytest.raises(ValueError, match=r"--overlap off.*CUDA_ERROR_STREAM_CAPTURE|CUDA_ERROR_STREAM_CAPTURE.*--overlap off"):
    pipe.run(["label", "train_shape"])
  assert not (tmp_path / "w" / "stages.json").exists()  # refused before any stage ran
  pipe.run([])  # without train_shape there is nothing beside the labelling: nothing refused


def test_warp_label_job_writes_valid_shards_that_agree_with_c_mujoco(tmp_path):
  """``dggn label --backend warp``'s job: the same grasps (same shard seeds) as the C MuJoCo job,
  shards that pass the schema, labels that agree."""
  from dggn_jax.data.schema import validate
  from dggn_jax.data.shards import read_shard
  from dggn_jax.sim.label import label_scenes
  from test_label import JOB, SCENES, SETTINGS

  warp = label_scenes(SCENES, tmp_path / "warp", SETTINGS, seed=7,
                      job=dataclasses.replace(JOB, backend="warp", batch_size=16), progress=False)
  c = label_scenes(SCENES, tmp_path / "c", SETTINGS, seed=7,
                   job=dataclasses.replace(JOB, backend="mujoco", processes=1), progress=False)
  agree = total = 0
  for p_w, p_c in zip(warp, c):
    a_w, meta = read_shard(p_w)
    a_c, _ = read_shard(p_c)
    validate(a_w, meta)
    assert meta["job"]["backend"] == "warp"
    np.testing.assert_array_equal(a_w["action"], a_c["action"])
    agree += int(np.sum(a_w["label"] == a_c["label"]))
    total += len(a_w["label"])
  assert total > 0 and agree / total >= MIN_AGREEMENT, (agree, total)


def test_mismatched_mujoco_and_mjx_name_the_versions(box_trials, monkeypatch):
  import dggn_jax.sim.warp as warp_mod

  def put_model(*_, **__):  # what mujoco-mjx 4.1.0 does on mujoco 4.2.0
    raise AttributeError("'mujoco._structs.MjModel' object has no attribute 'nefm0dof'")

  monkeypatch.setattr(warp_mod.mjx, "put_model", put_model)
  with pytest.raises(ImportError, match=r"mujoco-mjx .*Warp backend does not work with mujoco .*nefm0dof"):
    WarpLabeller(box_trials[0], 4)


def test_warp_out_of_memory_says_what_to_do(box_trials, monkeypatch):
  """An allocation failure inside a phase (MuJoCo Warp's, an FFI callback error from JAX) is raised
  as a MemoryError naming the phase, the batch, what JAX holds on a GPU and the fixes; another
  error passes through as it was."""
  import jax

  import dggn_jax.sim.warp as warp_mod

  def failing(message):
    def phase(*_):
      raise jax.errors.JaxRuntimeError(message)
    return phase

  lab = WarpLabeller(box_trials[0], 4)
  actions = np.zeros((3, 6), np.float32)
  for k in ("XLA_PYTHON_CLIENT_PREALLOCATE", "XLA_PYTHON_CLIENT_MEM_FRACTION"):
    monkeypatch.delenv(k, raising=False)
  lab._fns = {"placement": failing("UNKNOWN: FFI callback error: RuntimeError: Failed to allocate "
                                   "25165824 bytes on device 'cuda:0' [executable_name='jit__placement']")}
  with pytest.raises(MemoryError, match=r"^the placement phase at batch 4 could not allocate memory: lower the "
                                        r"batch size .*The error: UNKNOWN: .*Failed to allocate 25165824"):
    lab(actions)  # on a CPU: nothing about JAX's GPU share
  monkeypatch.setattr(warp_mod.jax, "default_backend", lambda: "gpu")
  with pytest.raises(MemoryError, match=r"JAX preallocated its share of the GPU's memory \(75 %, its default\); "
                                        r"set XLA_PYTHON_CLIENT_PREALLOCATE=false .*lower the batch size"):
    lab(actions)
  monkeypatch.setenv("XLA_PYTHON_CLIENT_MEM_FRACTION", "0.5")
  with pytest.raises(MemoryError, match=r"\(XLA_PYTHON_CLIENT_MEM_FRACTION=0.5\)"):
    lab(actions)
  monkeypatch.setenv("XLA_PYTHON_CLIENT_PREALLOCATE", "false")
  with pytest.raises(MemoryError, match=r"could not allocate memory: lower the batch size"):
    lab(actions)
  lab._fns = {"placement": failing("INTERNAL: something else")}
  with pytest.raises(jax.errors.JaxRuntimeError, match="something else"):
    lab(actions)


def test_warp_logs_warnings_only_unless_asked(monkeypatch):
  import warp

  import dggn_jax.sim.warp as warp_mod
  monkeypatch.setattr(warp.config, "log_level", warp.LOG_INFO)  # Warp's default; restored after
  monkeypatch.setenv(warp_mod.WARP_VERBOSE_ENV, "1")
  warp_mod.quiet_warp()
  assert warp.config.log_level == warp.LOG_INFO
  for off in ("0", "false", None):
    if off is None:
      monkeypatch.delenv(warp_mod.WARP_VERBOSE_ENV)
    else:
      monkeypatch.setenv(warp_mod.WARP_VERBOSE_ENV, off)
    monkeypatch.setattr(warp.config, "log_level", warp.LOG_INFO)
    warp_mod.quiet_warp()
    assert warp.config.log_level == warp.LOG_WARNING, off
  monkeypatch.setattr(warp.config, "log_level", warp.LOG_WARNING + 10)  # a user's quieter choice stands
  warp_mod.quiet_warp()
  assert warp.config.log_level == warp.LOG_WARNING + 10


def test_graph_mode_is_staged_on_a_gpu_and_can_be_chosen(monkeypatch):
  import dggn_jax.sim.warp as warp_mod
  from mujoco.mjx.warp import types as mjxw_types

  monkeypatch.delenv(warp_mod.GRAPH_MODE_ENV, raising=False)
  assert warp_mod.graph_mode_name("gpu") == "WARP_STAGED" == warp_mod.GPU_GRAPH_MODE
  assert warp_mod.graph_mode_name("cpu") is None and warp_mod._graph_mode("cpu") == {}
  monkeypatch.setenv(warp_mod.GRAPH_MODE_ENV, "NONE")
  assert warp_mod._graph_mode("gpu") == {"graph_mode": mjxw_types.GraphMode.NONE}
  monkeypatch.setenv(warp_mod.GRAPH_MODE_ENV, "STAGED")
  with pytest.raises(ValueError, match=r"'STAGED' is not a Warp graph mode; use one of .*WARP_STAGED"):
    warp_mod._graph_mode("cpu")


def test_warp_processes_leave_gpu_memory_to_warp(monkeypatch):
  """A fresh process turns JAX's preallocation off; a user's own choice, or a JAX already started
  (this test process), is left alone."""
  import os
  import subprocess
  import sys

  from dggn_jax.sim.warp import leave_gpu_memory_to_warp

  code = ("import os; from dggn_jax.sim.warp import leave_gpu_memory_to_warp as f; "
          "print(f(), os.environ.get('XLA_PYTHON_CLIENT_PREALLOCATE'))")
  env = {k: v for k, v in os.environ.items() if not k.startswith("XLA_PYTHON_CLIENT_")}
  run = lambda extra: subprocess.run([sys.executable, "-c", code], env={**env, **extra}, capture_output=True,
                                     text=True, check=True).stdout.split()[-2:]
  assert run({}) == ["True", "false"]
  assert run({"XLA_PYTHON_CLIENT_MEM_FRACTION": "0.5"}) == ["False", "None"]
  for k in ("XLA_PYTHON_CLIENT_PREALLOCATE", "XLA_PYTHON_CLIENT_MEM_FRACTION"):
    monkeypatch.delenv(k, raising=False)
  import jax
  jax.devices()  # started
  assert not leave_gpu_memory_to_warp() and "XLA_PYTHON_CLIENT_PREALLOCATE" not in os.environ
  monkeypatch.setenv("XLA_PYTHON_CLIENT_PREALLOCATE", "false")
  assert leave_gpu_memory_to_warp()


def test_a_warp_recipe_run_turns_preallocation_off_before_jax_starts(tmp_path):
  """`dggn reproduce` with a Warp label section, or a Warp planner alone: loading and checking the
  recipe (which builds the planners), the workdir check and --overlap auto start JAX's backends, if
  at all, only after the pipeline has turned preallocation off (on the H100 a planner's jnp constant
  once started JAX first, preallocating 75 % of the card, and MuJoCo Warp then failed to allocate
  24 MiB in the label stage; overlap_pays asks JAX for its backend when the labels are C MuJoCo)."""
  import os
  import subprocess
  import sys

  # dggn reproduce's own path (pipeline_cli._run: recipe, workdir check, --overlap auto) up to the
  # stages: JAX's backends start, if at all, only after preallocation is off
  code = ("import os, sys; from jax._src import xla_bridge as xb; from dggn_jax import pipeline, pipeline_cli; "
          "seen = ['unstarted']; first = xb.backends; "
          "xb.backends = lambda: (xb.backends_are_initialized() or seen.__setitem__(0, "
          "os.environ.get('XLA_PYTHON_CLIENT_PREALLOCATE'))) or first(); "
          "pipeline.Pipeline.run = lambda self, stages: {}; "
          "pipeline_cli._run('quickstart', sys.argv[1], ['objects'], False, [sys.argv[2]]); "
          "print(seen[0], os.environ.get('XLA_PYTHON_CLIENT_PREALLOCATE'))")
  env = {k: v for k, v in os.environ.items() if not k.startswith("XLA_PYTHON_CLIENT_")}
  for i, setting in enumerate(('label.job.backend="warp"', 'plan.backend="warp"')):  # or only the planner's
    # (with C MuJoCo labels, --overlap auto asks JAX for its backend: after the pipeline's set-up)
    out = subprocess.run([sys.executable, "-c", code, str(tmp_path / f"run{i}"), setting], env=env,
                         capture_output=True, text=True, check=True).stdout.split()[-2:]
    assert out[1] == "false" and out[0] in ("unstarted", "false"), (setting, out)


@pytest.fixture(scope="module")
def group_scenes():
  """Three scenes: two different boxes (both named "box"; other mass and friction) and the first box
  again, upside down (so the group parks the second box's pieces under the table); each with its own trial model and prepared grasps (``dggn label``'s seeds, perturbed by 1 cm /
  5 deg)."""
  from dggn_jax.scene import ObjectPose
  from dggn_jax.sim.label import _prepare
  from dggn_jax.sim.gripper import GripperSpec
  from test_label import JOB, SCENES, SETTINGS

  (a, box, pose_a), (b, box_b, pose_b) = SCENES
  box_b = dataclasses.replace(box_b, mass=0.5, friction=0.6)  # mass and friction differ too
  upside_down = ObjectPose((-0.03, 0.02, 0.0), (0.0, 0.92, -0.39, 0.0))  # tipped: parked pieces below the table
  scenes = [(a, box, pose_a), (b, box_b, pose_b), ("c", box, upside_down)]
  job = dataclasses.replace(JOB, backend="warp", pos_std=0.01, rot_std=0.09)  # near the seeds: some hold
  settings = SETTINGS.replace(early_exit=True, palm_contacts=False)  # as the preset: a separate check model
  prepared = [_prepare(sc, settings, 3, job, GripperSpec(), with_mjx=False) for sc in scenes]
  return scenes, [p[1] for p in prepared], [p[0].actions for p in prepared]


def test_group_model_labels_like_each_scene_own_model(group_scenes):
  """One Warp model for three scenes (``WarpGroupLabeller``): the labels, rises and collision
  verdicts of every scene's own model, with one compile for the group."""
  from dggn_jax.sim.warp import WarpGroupLabeller, group_trial_model

  scenes, tms, actions = group_scenes
  gtm, tables = group_trial_model(tms, [sc[1] for sc in scenes])
  assert len(gtm.object_geoms) == 2 * len(scenes[0][1].pieces)  # "a" and "c" share an object
  assert tables["model"]["geom_pos"].shape == (3, gtm.mj_model.ngeom, 3)
  group = WarpGroupLabeller(tms, [sc[1] for sc in scenes], 16, min_batch=4)
  got = group([2, 0, 1], [actions[2], actions[0], actions[1]])
  assert group.log[-1]["grasps"] == sum(len(a) for a in actions)
  for k, res in zip([2, 0, 1], got):
    own = WarpLabeller(tms[k], 16, min_batch=4)(actions[k])
    for f in ("success", "in_collision", "valid"):
      np.testing.assert_array_equal(res[f], own[f], err_msg=f"scene {k} {f}")
    np.testing.assert_allclose(res["object_rise"], own["object_rise"], atol=1e-5)
  assert all(r["success"].any() and not r["success"].all() for r in got)  # both outcomes in every scene


def test_the_first_group_warms_up_while_the_seeds_are_sampled(group_scenes, monkeypatch):
  """``dggn label --backend warp`` builds the first group's labeller from the scenes alone and warms
  it up (Warp's kernels loaded, the programs a labelling of its grasps starts with compiled ahead)
  in a thread during seed sampling: nothing runs or is logged by the warm-up, the labelling calls
  the programs compiled ahead and gives the labels of a labeller of the prepared trial models,
  and the job labels the group on that very labeller."""
  from dggn_jax.sim import label, warp
  from test_label import SETTINGS
  scenes, tms, actions = group_scenes
  settings = SETTINGS.replace(early_exit=True, palm_contacts=False)
  n = sum(len(a) for a in actions)
  warm = label._warmed_up_labeller(scenes, settings, tms[0].gripper, 16, grasps=n)
  assert warm.log == [] and warm.kernels["modules"] > 20
  assert set(warm._compiled) == {("placement", b) for b in warm.sizes_for(n)} | {("close", 16), ("lift", 16)}
  sized = warp.WarpGroupLabeller(tms, [a for _, a, _ in scenes], 16, min_batch=4)  # sizes 4, 8, 16
  seen = []
  sized.compile_phases = lambda pairs: seen.append(list(pairs))
  for grasps in (3, 9, 20, None):  # placement at every size those grasps run at; close and lift at the first
    sized.warm_up(grasps)
  assert seen == [[("placement", 4), ("close", 4), ("lift", 4)], [("placement", 16), ("close", 16), ("lift", 16)],
                  [("placement", 16), ("placement", 4), ("close", 16), ("lift", 16)],
                  [("placement", 16), ("close", 16), ("lift", 16)]]
  called = []
  for key, program in list(warm._compiled.items()):
    warm._compiled[key] = lambda *a, key=key, program=program: called.append(key) or program(*a)
  fresh = warp.WarpGroupLabeller(tms, [a for _, a, _ in scenes], 16)
  for got, want in zip(warm([0, 1, 2], actions), fresh([0, 1, 2], actions)):
    for k in ("success", "in_collision", "valid"):
      np.testing.assert_array_equal(got[k], want[k])
  assert {k for k in called if k[0] == "placement"} == {("placement", b) for b in warm.sizes_for(n)}
  made, warmed = [], []
  init, warm_up = warp.WarpGroupLabeller.__init__, warp.WarpLabeller.warm_up
  monkeypatch.setattr(warp.WarpGroupLabeller, "__init__", lambda self, *a, **k: made.append(self) or init(self, *a, **k))
  monkeypatch.setattr(warp.WarpLabeller, "warm_up", lambda self, grasps=None: warmed.append(self) or warm_up(self, grasps))
  monkeypatch.setattr(label, "_warm_up_pays", lambda: True)  # (a GPU's choice; on this CPU it is off)
  monkeypatch.setattr(label, "_simulate", lambda preps, job, run: [{"labeller": run} for _ in preps])
  monkeypatch.setattr(label, "_finish", lambda prep, res, *a: res["labeller"])
  from test_label import JOB
  todo = [(sc, f"shard{i}") for i, sc in enumerate(scenes)]
  job = dataclasses.replace(JOB, backend="warp", batch_size=16)
  list(label._warp_labelled(todo, settings, 3, job, tms[0].gripper, 1, False))
  assert len(made) == 1 and warmed == made  # one group (three scenes), the warmed-up labeller labelled it
  # Two groups: the second's labeller is built and warmed up for its grasps before any group labels,
  # each labels its group and is closed after it; after a failure the ones not reached are closed too.
  made.clear(), warmed.clear()
  events = []
  close = warp.WarpLabeller.close
  monkeypatch.setattr(warp.WarpLabeller, "warm_up", lambda self, grasps=None: events.append(
      ("warm", self._num_scenes, grasps)) or warmed.append(self) or warm_up(self, grasps))
  monkeypatch.setattr(warp.WarpLabeller, "close", lambda self: events.append(("close", self._num_scenes)) or close(self))
  monkeypatch.setattr(warp, "group_scenes", lambda assets: [[0], [1, 2]])
  monkeypatch.setattr(label, "_simulate", lambda preps, job, run: events.append(("label", len(preps))) or [
      {"labeller": run} for _ in preps])
  list(label._warp_labelled(todo, settings, 3, job, tms[0].gripper, 1, False))
  assert len(made) == 2 and set(warmed) == set(made)
  preps = label._prepared_in_pool(label._prepare_warp, [(sc, settings, 3, job, tms[0].gripper) for sc in scenes[1:]],
                                  1, False)
  second = sum(len(p[0].actions) for p in preps)  # the second group's grasps, exactly
  assert sorted(events[:2]) == [("warm", 1, job.num_seeds * job.draws_per_seed), ("warm", 2, second)]
  assert events[2:] == [("label", 1), ("close", 1), ("label", 2), ("close", 2)]
  made.clear(), warmed.clear(), events.clear()
  monkeypatch.setattr(label, "_simulate", lambda preps, job, run: (_ for _ in ()).throw(RuntimeError("broke")))
  with pytest.raises(RuntimeError, match="broke"):
    list(label._warp_labelled(todo, settings, 3, job, tms[0].gripper, 1, False))
  assert sorted(n for what, n, *_ in events if what == "close") == [1, 2]


def test_group_labeller_checks_its_input(group_scenes):
  from dggn_jax.sim.warp import WarpGroupLabeller, group_trial_model

  scenes, tms, actions = group_scenes
  with pytest.raises(ValueError, match="one asset per trial model"):
    group_trial_model(tms, [scenes[0][1]])
  group = WarpGroupLabeller(tms[:2], [sc[1] for sc in scenes[:2]], 8)
  with pytest.raises(ValueError, match=r"scene indices must be in \[0, 2\)"):
    group([0, 2], actions[:2])
  with pytest.raises(ValueError, match="2 scenes for 1 action sets"):
    group([0, 1], actions[:1])
  with pytest.raises(ValueError, match=r"\(N, 6\)"):
    group([0], [actions[0][:, :5]])
  assert group([], []) == []  # a round of balanced drawing with nothing left to draw


def test_scene_executor_runs_warp_scenes_on_group_models(group_scenes, monkeypatch):
  """The planner's executor with backend "warp": consecutive scenes grouped up to GROUP_OBJECTS
  objects (here 2: all three scenes in one group), a call's rows of every scene labelled in one
  group call, with the labels of that group's own labeller."""
  import dggn_jax.sim.warp as warp_mod
  from dggn_jax.sim.executor import SceneExecutor
  from test_label import SETTINGS

  scenes, tms, actions = group_scenes
  monkeypatch.setattr(warp_mod, "GROUP_OBJECTS", 1)
  assert warp_mod.group_scenes([sc[1] for sc in scenes]) == [[0], [1], [2]]
  monkeypatch.setattr(warp_mod, "GROUP_OBJECTS", 2)
  assert warp_mod.group_scenes([sc[1] for sc in scenes]) == [[0, 1, 2]]  # "c" is "a"'s object
  assert warp_mod.group_scenes([scenes[0][1], scenes[1][1], scenes[1][1], scenes[0][1]]) == [[0, 1, 2, 3]]
  ex = SceneExecutor(scenes, SETTINGS.replace(early_exit=True, palm_contacts=False), backend="warp", batch_size=16)
  idx = np.repeat(np.arange(3), [len(a) for a in actions])[::-1].copy()  # rows of all scenes, mixed
  acts = np.concatenate(actions)[::-1].copy()
  got = ex(idx, acts)
  want = warp_mod.WarpGroupLabeller(tms, [sc[1] for sc in scenes], 16)([0, 1, 2], actions)
  np.testing.assert_array_equal(got, np.concatenate([w["success"] for w in want])[::-1])
  assert len({id(ex._warp_group(i)[0]) for i in range(3)}) == 1
  np.testing.assert_array_equal(ex.run_scene(1, actions[1])["success"], want[1]["success"])


def test_with_warp_labels_on_a_gpu_the_kernels_compile_from_the_stage_after_objects(tmp_path, monkeypatch):
  """The pipeline compiles MuJoCo Warp's kernels (for a scene of the first training object) in a
  thread from the first stage after ``objects``, once; not with C MuJoCo labels or on a CPU."""
  import time

  from dggn_jax import pipeline
  from dggn_jax.recipe import load_recipe
  from dggn_jax.sim import label, warp_kernels
  from dggn_jax.sim.warp import CONTACTS_PER_GRASP, ROWS_PER_GRASP
  from test_pipeline import _stub_stages

  recipe = load_recipe("quickstart", ['label.job.backend="warp"'])
  pipe = pipeline.Pipeline(recipe, tmp_path / "w", progress=False)
  pipe.run(["objects"])  # the real set: the thread builds a trial model of one of its objects
  calls = []
  monkeypatch.setattr(warp_kernels, "compile_kernels", lambda models, *size: calls.append((models, size))
                      or {"modules": 7, "seconds": 0.5})
  monkeypatch.setattr(label, "_warm_up_pays", lambda: True)
  events = []
  _stub_stages(pipe, monkeypatch, events, seconds=0.01)
  pipe.run(["objects", "render", "label"])
  deadline = time.time() + 120
  while not pipe._warp_kernels["finished"] and time.time() < deadline:
    time.sleep(0.1)
  box = pipe._warp_kernels
  from dggn_jax.objects.sets import ObjectSet
  assert "error" not in box, box
  assert box["modules"] == 7 and box["object"] == ObjectSet.load(pipeline.objects_dir(recipe, pipe.workdir)).names("train")[0]
  batch = recipe.label_job("label").batch_size
  assert len(calls) == 1 and calls[0][1] == ([batch], CONTACTS_PER_GRASP, ROWS_PER_GRASP)
  models = calls[0][0]
  assert len(models) == 2 and models[0].nbody > 2  # the trial model and its placement check model
  pipe.run(["render", "label"])  # once per pipeline
  assert len(calls) == 1
  for i, (setting, gpu) in enumerate((('label.job.backend="mujoco"', True), ('label.job.backend="warp"', False))):
    monkeypatch.setattr(label, "_warm_up_pays", lambda gpu=gpu: gpu)
    other = pipeline.Pipeline(load_recipe("quickstart", [setting]), tmp_path / f"other{i}", progress=False)
    _stub_stages(other, monkeypatch, events, seconds=0.01)
    other.run(["render", "label"])
    assert other._warp_kernels is None


def test_after_its_warm_up_a_group_labelling_loads_no_kernel_and_compiles_nothing(group_scenes, monkeypatch):
  """A group labeller warmed up for its grasps (kernels recorded with the group's per-grasp Model
  fields at each batch size, programs compiled ahead) labels them without loading a Warp module or
  tracing a phase program: all of it was done before the first launch."""
  from warp._src.context import Module
  from dggn_jax.sim import warp
  scenes, tms, actions = group_scenes
  lab = warp.WarpGroupLabeller(tms, [a for _, a, _ in scenes], 16, min_batch=16)  # one size: every phase ahead
  lab.warm_up(sum(len(a) for a in actions))
  original, fresh = Module.load, []

  def load(module, device, block_dim=None, *args, **kwargs):
    before = list(module.execs.values())
    out = original(module, device, block_dim, *args, **kwargs)
    if out is not None and all(out is not e for e in before):
      fresh.append(module.name)
    return out

  monkeypatch.setattr(Module, "load", load)
  traced = {p: fn._cache_size() for p, fn in warp._PHASES.items()}
  out = lab([0, 1, 2], actions)
  assert not fresh, f"loaded at the first launch: {fresh}"
  # no phase program traced or compiled: those compiled ahead ran (the outcome's few eager jnp
  # ops outside the phases compile on their first use in a process, as they always did)
  assert {p: fn._cache_size() for p, fn in warp._PHASES.items()} == traced
  assert any(r["success"].any() for r in out)
