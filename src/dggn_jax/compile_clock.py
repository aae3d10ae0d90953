"""Seconds JAX spent compiling, per thread: what the pipeline's stage table reports as compilation.

JAX reports each program's tracing, lowering and XLA compilation through ``jax.monitoring``; a
program loaded from the persistent compilation cache reports its tracing and lowering only. The
listener runs in the compiling thread, so a stage that trains in a thread beside another (the
shape network beside the labelling) is charged its own compilation only.

    from dggn_jax import compile_clock
    t0 = compile_clock.seconds()
    ...                                   # JAX work in this thread
    spent = compile_clock.seconds() - t0
"""

from __future__ import annotations

import threading
from collections import defaultdict

EVENTS = ("/jax/core/compile/jaxpr_trace_duration",
          "/jax/core/compile/jaxpr_to_mlir_module_duration",
          "/jax/core/compile/backend_compile_duration")

_lock = threading.Lock()
_by_thread: dict[int, float] = defaultdict(float)
_installed = False


def _listen(event: str, duration: float, **_) -> None:
  if event in EVENTS:
    with _lock:
      _by_thread[threading.get_ident()] += float(duration)


def install() -> None:
  """Start counting (once per process; imports JAX)."""
  global _installed
  with _lock:
    if _installed:
      return
    import jax
    jax.monitoring.register_event_duration_secs_listener(_listen)
    _installed = True


def seconds() -> float:
  """Compilation seconds of the calling thread since ``install()`` (0 before it)."""
  with _lock:
    return _by_thread.get(threading.get_ident(), 0.0)
