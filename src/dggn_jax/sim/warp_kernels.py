"""MuJoCo Warp's kernels for a trial model, compiled side by side before its first step needs them.

A first MJX-Warp step on a bare GPU machine compiles MuJoCo Warp's kernels one after another, each
as it is first launched, with one core busy and the others idle; the convex collision kernel alone
takes tens of seconds. Compiled this way from the render stage on, the label stage of a bare machine
is about a third shorter (docs/performance.md).
``compile_kernels`` runs the trial's ``forward`` and ``step`` once on MuJoCo Warp's own Model and
Data of the trial model (built as MJX builds them) with every launch recorded instead of run
(``_recorded``: Warp's ``launch`` asks the kernel's module to load, is answered nothing, and
returns), then loads the recorded modules on a few threads, where NVRTC compiles them side by side.
The real step then finds them loaded: Warp names the modules of generated kernels by the hash of
their code, so the same kernels generated again (by MJX's FFI call) are the same modules.
"""

from __future__ import annotations

import contextlib
import os
import threading
import time
from concurrent.futures import Future

_RECORD_LOCK = threading.Lock()  # one recording at a time (it patches a class of Warp's)
_RECORDING = threading.local()
# Held by whatever switches Warp's process-wide default device (``warp.ScopedDevice``: MJX's
# put_model / make_data and the recording) or traces an MJX-Warp program (Warp's FFI callable
# numbers its calls without a lock of its own: two threads tracing at once could give one
# program another's static inputs, e.g. its world count). Re-entrant; XLA's compile itself runs
# outside it, side by side.
WARP_HOST_LOCK = threading.RLock()


def jax_warp_device():
  """The Warp device of JAX's first device (where MJX's FFI calls run): resolved explicitly, not
  from Warp's default device, which another thread may have switched for a moment."""
  import jax
  import warp
  return warp.device_from_jax(jax.devices()[0])


def quiet_overflow() -> int:
  """The ``warn_overflow`` flags of the trial's models: every overflow reported except the
  solver's iteration limits, which the labelling preset's 10 iterations reach by design. It is
  compiled into MuJoCo Warp's collision kernels, so the recorded ones must have it too."""
  from mujoco.mjx.third_party.mujoco_warp import OverflowType
  return int(OverflowType.ALL & ~(OverflowType.ITERATIONS | OverflowType.LS_ITERATIONS))


@contextlib.contextmanager
def _recorded(loads: list):
  """Within: this thread's Warp launches append (module, device, block_dim) to ``loads`` and run
  nothing; a ``capture_while`` runs its body once (its condition is never computed). Other
  threads' launches run as usual."""
  import warp
  from warp._src.context import Module

  with _RECORD_LOCK:
    original_load, original_while = Module.load, warp.capture_while
    original_suggest = warp.get_suggested_block_size

    def load(module, device, block_dim=None, *args, **kwargs):
      if getattr(_RECORDING, "loads", None) is None:
        return original_load(module, device, block_dim, *args, **kwargs)
      _RECORDING.loads.append((module, device, block_dim))
      return None  # launch returns without running the kernel

    def capture_while(condition, while_body, stream=None, **kwargs):
      if getattr(_RECORDING, "loads", None) is None:
        return original_while(condition, while_body, stream=stream, **kwargs)
      while_body(**kwargs)

    def get_suggested_block_size(kernel, device=None):
      # the occupancy query loads the kernel's module at its default block size; on the
      # recording's CPU arrays it would answer (1, 1) without loading: record that load for
      # the device the recording is for (Warp's default device within it)
      if getattr(_RECORDING, "loads", None) is None:
        return original_suggest(kernel, device)
      _RECORDING.loads.append((kernel.module, warp.get_device(), kernel.module.options["block_dim"]))
      return 256, 1

    Module.load, warp.capture_while = load, capture_while
    warp.get_suggested_block_size = get_suggested_block_size
    _RECORDING.loads = loads
    try:
      yield loads
    finally:
      _RECORDING.loads = None
      Module.load, warp.capture_while = original_load, original_while
      warp.get_suggested_block_size = original_suggest


def step_modules(mj_model, batch: int, naconmax: int, njmax: int, device=None,
                 batched: tuple = ()) -> list[tuple]:
  """(module, block_dim) of each kernel module that MuJoCo Warp's ``forward`` and ``step`` of
  ``mj_model`` launch on ``device`` (default: ``jax_warp_device()``) for ``batch`` worlds with a
  pool of ``naconmax`` contacts and ``njmax`` constraint rows a world; nothing runs or compiles.
  ``batched``: Model fields the trial gives per world (a group model's ``WORLD_FIELDS``), which
  MJX passes with a leading axis of ``batch``; some kernels are generated for those shapes."""
  import warp
  from mujoco.mjx.third_party import mujoco_warp as mjwarp

  device = warp.get_device(device) if device is not None else jax_warp_device()
  with WARP_HOST_LOCK:
    with warp.ScopedDevice("cpu"):  # as mujoco.mjx.put_model / make_data build them (no launches)
      m = mjwarp.put_model(mj_model)
      d = mjwarp.make_data(mj_model, nworld=1, naconmax=int(naconmax), njmax=int(njmax))
      for name in batched:
        a = getattr(m, name)
        setattr(m, name, warp.empty((int(batch),) + tuple(a.shape[1:]), dtype=a.dtype))
    m.opt.warn_overflow = quiet_overflow()
    d.nworld = int(batch)  # as MJX's FFI call sets it from the batch
    loads: list = []
    with warp.ScopedDevice(device), _recorded(loads):
      mjwarp.forward(m, d)
      mjwarp.step(m, d)
  seen, out = set(), []
  for module, dev, block_dim in loads:
    if dev == device and (module, block_dim) not in seen:
      seen.add((module, block_dim))
      out.append((module, block_dim))
  return out


# Modules loading or loaded, shared by every call of the process: a module that one call (say,
# an early compile of the first group's kernels) has under way is waited for, not compiled again
# (Warp's Module.load has no lock of its own; two threads would both compile it).
_LOADS: dict = {}  # (module, device alias, block_dim) -> Future
_LOADS_LOCK = threading.Lock()
_PENDING: set = set()  # Futures of compile_kernels calls still recording (not yet in _LOADS)
# Compiles at a time. Warp generates each module's code under one process-wide lock and only the
# NVRTC compile after it runs side by side, and the convex collision kernel's compile is the long
# pole (about as long as all the other modules together): three threads beside it finish the rest
# within it. Sixteen, beside the rendering's processes on every core, stretched both that kernel and
# the render stage (docs/performance.md).
COMPILE_THREADS = 4
_SLOTS = threading.BoundedSemaphore(max(1, min(COMPILE_THREADS, os.cpu_count() or 1)))


def _submit(fn, **kwargs) -> Future:
  """``fn(**kwargs)`` in a daemon thread once one of the process's compile slots is free: a Future
  of it. Daemon threads: an interrupted run does not wait for the compiles."""
  future = Future()

  def work():
    with _SLOTS:
      try:
        future.set_result(fn(**kwargs))
      except BaseException as e:  # noqa: BLE001 - handed to whoever waits for it
        future.set_exception(e)

  threading.Thread(target=work, name="dggn-warp-compile", daemon=True).start()
  return future


def compile_kernels(mj_models, batches, contacts_per_grasp: int, njmax: int, device=None,
                    batched: tuple = ()) -> dict:
  """Compiles and loads, ``COMPILE_THREADS`` at a time, the kernel modules that the trial's steps of
  each of ``mj_models`` will launch on ``device`` at each batch size of ``batches`` (``step_modules``
  with a pool of ``contacts_per_grasp`` slots a world; all recorded before any wait, so that a
  size's own kernels do not queue behind another's long compile; MJX's own FFI module loads when
  its calls are traced); a module that is loaded, or loading for an earlier call, is not compiled
  again (one that failed is tried again). Returns {"modules": how many, "seconds": until all were
  loaded}; a compile error is raised here."""
  import warp

  device = warp.get_device(device) if device is not None else jax_warp_device()
  t0 = time.perf_counter()
  pending = Future()  # this call, for wait_for_compiles, until its loads are all submitted
  with _LOADS_LOCK:
    _PENDING.add(pending)
  try:
    todo = [x for b in dict.fromkeys(int(b) for b in batches) for m in mj_models
            for x in step_modules(m, b, b * int(contacts_per_grasp), njmax, device, batched)]
    futures = []
    with _LOADS_LOCK:
      for module, block_dim in dict.fromkeys(todo):
        key = (module, device.alias, block_dim)
        old = _LOADS.get(key)
        if old is None or (old.done() and old.exception() is not None):
          _LOADS[key] = _submit(warp.force_load, device=device, modules=[module], block_dim=block_dim,
                                max_workers=0)
        futures.append(_LOADS[key])
  finally:
    with _LOADS_LOCK:
      _PENDING.discard(pending)
    pending.set_result(None)
  for f in futures:
    f.result()  # re-raises a compile error
  return {"modules": len(futures), "seconds": round(time.perf_counter() - t0, 2)}


def wait_for_compiles() -> None:
  """Waits for every module load that any call of this process has under way (errors are raised
  where the module is needed): the labelling calls it before its first launch, so that no compile
  thread (an early compile for another model, say) loads a module during its Warp graph captures."""
  with _LOADS_LOCK:
    futures = list(_PENDING)
  for f in futures:  # calls still recording: their loads are in _LOADS once these are done
    f.exception()
  with _LOADS_LOCK:
    futures = list(_LOADS.values())
  for f in futures:
    f.exception()
