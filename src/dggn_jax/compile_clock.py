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

EVENTS = {"/jax/core/compile/jaxpr_trace_duration": "trace",
          "/jax/core/compile/jaxpr_to_mlir_module_duration": "lower",
          "/jax/core/compile/backend_compile_duration": "backend"}  # XLA's own compile

_lock = threading.Lock()
_by_thread: dict[tuple[int, str], float] = defaultdict(float)
_installed = False


def _listen(event: str, duration: float, **_) -> None:
  kind = EVENTS.get(event)
  if kind is not None:
    with _lock:
      _by_thread[threading.get_ident(), kind] += float(duration)


def install() -> None:
  """Start counting (once per process; imports JAX)."""
  global _installed
  with _lock:
    if _installed:
      return
    import jax
    jax.monitoring.register_event_duration_secs_listener(_listen)
    _installed = True


def seconds(kinds=("trace", "lower", "backend")) -> float:
  """Compilation seconds of the calling thread since ``install()`` (0 before it): tracing,
  lowering and XLA's compile, or the ``kinds`` named (``("backend",)``: XLA's alone, which a
  program loaded from the persistent cache does not pay)."""
  me = threading.get_ident()
  with _lock:
    return sum(_by_thread.get((me, k), 0.0) for k in kinds)
