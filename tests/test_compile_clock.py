"""The compile clock: JAX compilation seconds per thread, and the stage record that carries them."""

import json
import threading

import jax
import jax.numpy as jnp

from dggn_jax import compile_clock, pipeline, report
from dggn_jax.recipe import load_recipe


def test_counts_the_calling_threads_compilation_only():
  compile_clock.install()
  compile_clock.install()  # once per process, however often asked
  t0 = compile_clock.seconds()
  jax.jit(lambda x: x * 3.0 + 1.0)(jnp.arange(7.0)).block_until_ready()  # a program new to this process
  assert compile_clock.seconds() > t0
  seen = {}

  def other():
    seen["before"] = compile_clock.seconds()
    jax.jit(lambda x: x - 5.0)(jnp.arange(9.0)).block_until_ready()
    seen["after"] = compile_clock.seconds()

  mine = compile_clock.seconds()
  th = threading.Thread(target=other)
  th.start()
  th.join()
  assert seen["after"] > seen["before"]  # (a thread's ident, hence its count, may be an ended one's)
  assert compile_clock.seconds() == mine  # its compilation is not charged to this thread
  # A cached program compiles nothing more.
  f = jax.jit(lambda x: x * 2.0)
  f(jnp.arange(5.0)).block_until_ready()
  again = compile_clock.seconds()
  f(jnp.arange(5.0)).block_until_ready()
  assert compile_clock.seconds() == again


def test_a_stage_records_what_it_spent_compiling(tmp_path, monkeypatch):
  pipe = pipeline.Pipeline(load_recipe("quickstart"), tmp_path, progress=False)
  monkeypatch.setattr(pipe, "stage_objects", lambda: {"objects": 3, "y": float(
      jax.jit(lambda x: jnp.sin(x).sum() * 1.25)(jnp.arange(11.0)))}, raising=False)
  monkeypatch.setattr(pipe, "stage_render", lambda: {"rendered": 0}, raising=False)
  pipe.run(["objects", "render"])
  rec = json.loads((tmp_path / "stages.json").read_text())
  assert 0 < rec["objects"]["compile_s"] <= rec["objects"]["seconds"] + 0.05
  assert "compile_s" not in rec["render"]  # nothing compiled
  md = report.times_markdown(rec)
  assert f"| objects | {rec['objects']['seconds']:.1f} | {rec['objects']['compile_s']:.1f} |" in md
  assert "| render |" in md and "| - |" in md
