"""MuJoCo Warp's kernels compiled ahead (``dggn_jax.sim.warp_kernels``): the recorded modules are the
ones the trial launches, recording runs nothing, and each module compiles once per process.

Runs on Warp's CPU device (warp-lang installed by the ``warp`` extra); skipped without warp-lang.
"""

import threading
import time

import numpy as np
import pytest

wp = pytest.importorskip("warp")

from warp._src.context import Module  # noqa: E402

from dggn_jax.scene import ObjectPose  # noqa: E402
from dggn_jax.sim import warp_kernels  # noqa: E402
from dggn_jax.sim.model import build_trial_model  # noqa: E402
from dggn_jax.sim.warp import CONTACTS_PER_GRASP, ROWS_PER_GRASP, WarpLabeller  # noqa: E402

from test_sim import BOX, SETTINGS  # noqa: E402


@wp.kernel
def _add_one(a: wp.array(dtype=wp.float32)):
  a[wp.tid()] = a[wp.tid()] + 1.0


def _loads_of(fn) -> set:
  """Names of the modules whose load ``fn()`` asked for (loaded already or not)."""
  original, names = Module.load, set()

  def load(module, device, block_dim=None, *args, **kwargs):
    names.add(module.name)
    return original(module, device, block_dim, *args, **kwargs)

  Module.load = load
  try:
    fn()
  finally:
    Module.load = original
  return names


def test_the_recorded_modules_are_every_module_a_labelling_run_launches():
  tm = build_trial_model(BOX, ObjectPose((0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0)), settings=SETTINGS)
  batch = 8
  models = [tm.mj_model, tm.check_model]
  recorded = {m.name for model in models
              for m, _ in warp_kernels.step_modules(model, batch, batch * CONTACTS_PER_GRASP, ROWS_PER_GRASP)}
  assert len(recorded) > 20 and any(n.startswith("ccd_kernel") for n in recorded)
  out = warp_kernels.compile_kernels(models, [batch], CONTACTS_PER_GRASP, ROWS_PER_GRASP)
  assert out["modules"] >= len(recorded)
  good = np.tile(np.array([[0.0, 0.0, 0.10, np.pi, 0.0, 0.0]], np.float32), (3, 1))  # the centred top grasp
  box = {}
  launched = _loads_of(lambda: box.update(WarpLabeller(tm, batch)(good)))
  assert box["success"].all()  # the physics ran (recording is over)
  missed = launched - recorded - {"mujoco.mjx.warp.ffi"}  # (MJX's own: loaded when its calls are traced)
  assert launched and not missed, f"launched but not recorded: {sorted(missed)}"


def test_recording_runs_nothing_in_its_thread_and_everything_in_others():
  a = wp.zeros(4, dtype=wp.float32, device="cpu")
  wp.launch(_add_one, dim=4, inputs=[a], device="cpu")  # loaded before: recording still runs nothing
  other = wp.zeros(4, dtype=wp.float32, device="cpu")
  bodies = []
  loads = []
  with warp_kernels._recorded(loads):
    wp.launch(_add_one, dim=4, inputs=[a], device="cpu")
    wp.capture_while(wp.ones(1, dtype=wp.int32, device="cpu"), while_body=lambda **kw: bodies.append(kw), x=1)
    t = threading.Thread(target=lambda: wp.launch(_add_one, dim=4, inputs=[other], device="cpu"))
    t.start()
    t.join()
  np.testing.assert_array_equal(a.numpy(), np.ones(4))  # the recorded launch did not run
  np.testing.assert_array_equal(other.numpy(), np.ones(4))  # the other thread's did
  assert [(m, d.alias) for m, d, _ in loads] == [(_add_one.module, "cpu")]
  assert bodies == [{"x": 1}]  # a loop whose condition never runs: its body once
  wp.launch(_add_one, dim=4, inputs=[a], device="cpu")  # after: launches run again
  np.testing.assert_array_equal(a.numpy(), np.full(4, 2.0))


def test_each_module_compiles_once_however_many_calls_ask_for_it(monkeypatch):
  calls, lock = [], threading.Lock()
  fake = [(object(), 256), (object(), 64)]

  def force_load(device, modules, block_dim, max_workers):
    time.sleep(0.2)  # a compile under way when the second call asks
    with lock:
      calls.append((modules[0], block_dim))

  monkeypatch.setattr(warp_kernels, "step_modules", lambda *a, **k: list(fake))
  monkeypatch.setattr(warp_kernels, "_LOADS", {})
  monkeypatch.setattr(wp, "force_load", force_load)
  results = []
  threads = [threading.Thread(target=lambda: results.append(warp_kernels.compile_kernels(["m"], [1], 1, 1, "cpu")))
             for _ in range(2)]
  for t in threads:
    t.start()
  for t in threads:
    t.join()
  assert sorted(calls, key=lambda c: id(c[0])) == sorted(fake, key=lambda c: id(c[0]))  # once each, both calls waited for them
  assert [r["modules"] for r in results] == [2, 2]

  def broken(**kw):
    raise RuntimeError("nvrtc: error in the kernel")

  monkeypatch.setattr(warp_kernels, "_LOADS", {})
  monkeypatch.setattr(wp, "force_load", lambda **kw: broken())
  with pytest.raises(RuntimeError, match="nvrtc"):
    warp_kernels.compile_kernels(["m"], [1], 1, 1, "cpu")
  calls.clear()  # a load that failed (say, in an early compile) is tried again by the next call
  monkeypatch.setattr(wp, "force_load", force_load)
  assert warp_kernels.compile_kernels(["m"], [1], 1, 1, "cpu")["modules"] == 2 and len(calls) == 2


def test_recording_counts_the_occupancy_query_and_leaves_it_alone_in_other_threads():
  """MuJoCo Warp asks Warp for a kernel's suggested block size, which loads its module (at the
  module's default block size); recorded, it loads nothing and answers a CUDA-like size."""
  loads = []
  with warp_kernels._recorded(loads):
    assert wp.get_suggested_block_size(_add_one, "cpu") == (256, 1)
    other = []
    t = threading.Thread(target=lambda: other.append(wp.get_suggested_block_size(_add_one, "cpu")))
    t.start()
    t.join()
  assert other == [(1, 1)]  # Warp's own answer on a CPU
  assert [(m, b) for m, _, b in loads] == [(_add_one.module, _add_one.module.options["block_dim"])]


def test_waiting_for_compiles_waits_for_every_load_under_way(monkeypatch):
  """The labelling waits, before its first launch, for loads that other calls started."""
  slow = threading.Event()
  monkeypatch.setattr(warp_kernels, "step_modules", lambda *a, **k: [(object(), 256)])
  monkeypatch.setattr(warp_kernels, "_LOADS", {})
  monkeypatch.setattr(wp, "force_load", lambda **kw: (slow.wait(5), time.sleep(0.2)))
  t = threading.Thread(target=lambda: warp_kernels.compile_kernels(["m"], [1], 1, 1, "cpu"))
  t.start()
  deadline = time.time() + 30
  while not warp_kernels._LOADS and time.time() < deadline:
    time.sleep(0.01)
  assert warp_kernels._LOADS
  slow.set()
  t0 = time.perf_counter()
  warp_kernels.wait_for_compiles()
  assert time.perf_counter() - t0 >= 0.15 and all(f.done() for f in warp_kernels._LOADS.values())
  t.join()
