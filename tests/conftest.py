"""Test ordering for the parallel run README.md writes (`pytest -n 2 --dist loadfile`).

xdist's loadfile mode (with --no-loadscope-reorder) hands whole files to workers in collection
order, so the few files that hold most of the time (MJX compiles) go first and the many quick ones
fill in behind them, rather than one worker finishing the heavy late ones alone. A serial `pytest`
runs in this order too. No test reads another file's results; the one process-wide setting a file
changes is JAX's compilation cache (test_pipeline's in-process `dggn reproduce`), which changes
compile times, not results.
"""

import pytest

# Seconds per file, serial, on the 2-core CPU (pytest --durations, 2026-12-17); heaviest first.
HEAVY_FIRST = (
  "test_multi.py",     # ~380 s
  "test_label.py",     # ~275 s
  "test_train.py",     # ~250 s
  "test_collide.py",   # ~245 s
  "test_pipeline.py",  # ~245 s
  "test_warp.py",      # ~200 s
)


def pytest_collection_modifyitems(config, items):
  def rank(item):
    name = item.path.name
    return HEAVY_FIRST.index(name) if name in HEAVY_FIRST else len(HEAVY_FIRST)
  items.sort(key=rank)  # stable: within a file, and among the rest, collection order is kept



@pytest.fixture
def compile_cache(tmp_path):
  """A function that turns JAX's persistent compilation cache on, empty, in ``tmp_path/xla`` and
  for every program (no minimum compile time); the process's own setting is back after the test."""
  import jax
  from jax._src import compilation_cache
  saved = (jax.config.jax_compilation_cache_dir, jax.config.jax_persistent_cache_min_compile_time_secs)

  def enable():
    compilation_cache.reset_cache()
    jax.config.update("jax_compilation_cache_dir", str(tmp_path / "xla"))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)

  yield enable
  compilation_cache.reset_cache()
  jax.config.update("jax_compilation_cache_dir", saved[0])
  jax.config.update("jax_persistent_cache_min_compile_time_secs", saved[1])


@pytest.fixture
def cache_misses(monkeypatch):
  """(module name, thread name) of every program XLA compiles from here on that the persistent
  compilation cache did not supply (JAX logs a miss for every compile while the cache is off too)."""
  import threading

  from jax._src import compiler
  misses = []
  log_miss = compiler.log_persistent_cache_miss
  monkeypatch.setattr(compiler, "log_persistent_cache_miss", lambda name, key: (
      misses.append((name, threading.current_thread().name)), log_miss(name, key)))
  return misses
