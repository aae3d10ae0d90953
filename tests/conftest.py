"""Test ordering for the parallel run README.md writes (`pytest -n 2 --dist loadfile`).

xdist's loadfile mode (with --no-loadscope-reorder) hands whole files to workers in collection
order, so the few files that hold most of the time (MJX compiles) go first and the many quick ones
fill in behind them, rather than one worker finishing the heavy late ones alone. A serial `pytest`
runs in this order too. No test reads another file's results; the one process-wide setting a file
changes is JAX's compilation cache (test_pipeline's in-process `dggn reproduce`), which changes
compile times, not results.
"""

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
