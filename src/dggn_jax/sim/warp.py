"""The grasp trial on MJX's Warp implementation (``impl="warp"``, MuJoCo Warp kernels on NVIDIA GPUs;
Warp's CPU device runs the same code for development and tests).

Same protocol, settings and outcome as ``dggn_jax.sim.trial`` (read its docstring), on the same
``TrialModel``; only the implementation of MuJoCo underneath differs. The trial's own steps are
shared with the JAX trial (``trial.placed_check``, ``closed``, ``lifted``, the contact rules
``gripper_penetrations`` and ``pad_object_contacts``, ``outcome``). What differs:

* **Contacts are one pool for the whole batch.** MuJoCo Warp keeps every world's contacts in one
  array of ``naconmax`` slots tagged by world id, so the contact questions of the trial (does the
  gripper penetrate at placement? do both pads touch the object?) are asked of the pool after the
  vmapped phase, per world by a segment-max over the slots (``_per_world``). The pool is sized
  ``batch * contacts_per_grasp``; a phase that overflows it raises (dropped contacts would be
  wrong physics, i.e. wrong labels), saying which number to raise.
* **Phases run apart** (as ``TrialSettings.early_exit`` does for the JAX trial): placement,
  close, lift, through ``multi._staged``, which drops decided grasps between phases when the
  settings ask for it; otherwise every grasp runs every phase and the labels are the full
  trial's.
* **One device.** The JAX labellers spread a batch over every local device (``jax.sharding``);
  this one runs on the first, because MJX-Warp cannot yet be sharded (its FFI calls take the first
  visible device and the contact pool is one flat array; upstream: google-deepmind/mujoco#2837).
  On a machine with several GPUs, run one labelling process per GPU: ``CUDA_VISIBLE_DEVICES=i
  dggn label --backend warp --shard i/N ...`` (disjoint scenes, one output directory).

Requires the optional ``warp-lang`` package (``pip install 'dggn_jax[warp]'``); ``WarpLabeller``
raises an ImportError that says so when it is missing.
"""

from __future__ import annotations

import dataclasses
import os
import time
import warnings

import jax
import jax.numpy as jnp
import numpy as np

from dggn_jax.mjx_import import mjx
from dggn_jax.sim.model import PARK_ACTION, TrialModel
from dggn_jax.sim.multi import RESULT_FIELDS, STATE_FIELDS, _staged
from dggn_jax.sim.trial import (MjxTrial, TrialState, _CARRIED, closed, gripper_penetrations, lifted,
                                outcome, pad_object_contacts, placed_check)
from dggn_jax.sim.warp_kernels import WARP_HOST_LOCK, compile_kernels, quiet_overflow
from dggn_jax.versions import package_version

# Contact slots per grasp in the batch's pool and constraint rows per grasp, by default. The
# placement check is the crowded phase: at the appendix's noise most poses sink the palm into
# several pieces (cup_000, 64 grasps: 60 contacts a grasp on average, 338 rows in one grasp);
# the pool is shared, so a crowded grasp borrows from the others.
CONTACTS_PER_GRASP = 128
ROWS_PER_GRASP = 768


def _warp_available() -> bool:
  try:
    import warp  # noqa: F401
  except ImportError:
    return False
  return True


# Warp logs its start-up banner and a line per kernel module loaded (compiled or from its cache),
# each run about a hundred lines that break the stages' progress bars; dggn keeps Warp's warnings and
# errors only, unless this variable is set (to anything but 0, false or no): then Warp's own log
# level stands.
WARP_VERBOSE_ENV = "DGGN_WARP_VERBOSE"


def quiet_warp() -> None:
  """Warp's log down to warnings (``warp.config.log_level``), unless ``WARP_VERBOSE_ENV`` is set."""
  if os.environ.get(WARP_VERBOSE_ENV, "").lower() not in ("", "0", "false", "no"):
    return
  import warp
  warp.config.log_level = max(warp.config.log_level, warp.LOG_WARNING)


# MJX-Warp's CUDA-graph mode on a GPU. mujoco-mjx's default there, WARP, captures a graph for every
# new set of buffer addresses of an FFI call, and a graph keeps what MuJoCo Warp allocates inside it:
# over a phase's scan of steps that runs a card out of memory. WARP_STAGED copies the buffers into
# fixed staging buffers and replays one graph, several times faster than NONE (no graphs;
# benchmarks/results/label_warp_h100.json).
GPU_GRAPH_MODE = "WARP_STAGED"
GRAPH_MODE_ENV = "DGGN_WARP_GRAPH_MODE"


def graph_mode_name(platform: str) -> str | None:
  """The graph mode the trial asks ``mjx.put_model`` for: ``$DGGN_WARP_GRAPH_MODE`` if set (NONE,
  JAX, WARP, WARP_STAGED), else ``GPU_GRAPH_MODE`` on a GPU and MJX's own default (None) elsewhere."""
  return os.environ.get(GRAPH_MODE_ENV) or (GPU_GRAPH_MODE if platform == "gpu" else None)


def _graph_mode(platform: str) -> dict:
  name = graph_mode_name(platform)
  if name is None:
    return {}
  from mujoco.mjx.warp import types as mjxw_types
  if not hasattr(mjxw_types.GraphMode, name):
    raise ValueError(f"{GRAPH_MODE_ENV}={name!r} is not a Warp graph mode; use one of "
                     f"{[g.name for g in mjxw_types.GraphMode]}")
  return {"graph_mode": getattr(mjxw_types.GraphMode, name)}


def release_warp_graphs() -> int:
  """Frees the CUDA graphs that MJX-Warp's FFI calls captured and their staging buffers; returns
  how many calls held some. In ``WARP_STAGED`` mode every FFI call site of every compiled phase
  program keeps, for the life of the process, its graph and a staging copy of each buffer it was
  called with (Warp's own note: "we should have a way of freeing this"): at batch 16384 a few GB
  per program, so labelling object after object (a program per object, phase and batch size) runs
  a card out of memory after a few objects. A call whose graph was freed captures a new one the next
  time it runs. Call it when a labeller is done (``WarpLabeller.close``); a no-op where nothing was
  captured (Warp's CPU device, graph mode NONE). Graph mode JAX is left alone: there XLA's command
  buffers own the graphs, and the kept capture only keeps their kernels' modules loaded."""
  if not _warp_available():
    return 0
  import warp
  from warp._src.jax import ffi as wffi
  freed = 0
  # the callback lock: no FFI call of another thread replays or captures meanwhile
  with wffi._FFI_CALLBACK_LOCK, wffi._FFI_REGISTRY_LOCK:
    warp.synchronize()  # no graph still running on a buffer about to go
    for fn in wffi._FFI_CALLABLE_REGISTRY.values():
      if fn.graph_mode == wffi.JaxCallableGraphMode.JAX:
        continue
      freed += len(fn.captures)
      fn.captures.clear()  # mode WARP's cache
      for desc in fn.call_descriptors.values():
        if desc.capture is not None or desc.input_staging_arrays is not None:
          freed += 1
        desc.capture = None
        desc.input_staging_arrays = desc.output_staging_arrays = desc.static_staging_arrays = None
  return freed


def _preallocation_off() -> bool:
  """Whether this process's environment turns JAX's GPU preallocation off."""
  return os.environ.get("XLA_PYTHON_CLIENT_PREALLOCATE", "").lower() in ("false", "0")


def leave_gpu_memory_to_warp() -> bool:
  """Turns JAX's GPU memory preallocation off (XLA_PYTHON_CLIENT_PREALLOCATE=false) for a process
  that will run MuJoCo Warp, which allocates its own memory beside JAX's pool; by default JAX takes
  75 % of the card at start-up. Only possible before JAX starts its backends, and only when the
  user has not chosen (either variable set); returns whether preallocation is off, and warns when
  JAX already took the GPU's memory. Called by the label and pipeline commands that use the Warp
  backend, and by ``WarpLabeller``."""
  if _preallocation_off():
    return True
  if "XLA_PYTHON_CLIENT_PREALLOCATE" in os.environ or "XLA_PYTHON_CLIENT_MEM_FRACTION" in os.environ:
    return False
  from jax._src import xla_bridge
  if xla_bridge.backends_are_initialized():
    if jax.default_backend() == "gpu":
      warnings.warn("JAX started on the GPU before the Warp labeller, preallocating 75 % of its memory; "
                    "MuJoCo Warp allocates beside it and may run out. Set "
                    "XLA_PYTHON_CLIENT_PREALLOCATE=false before starting Python.", stacklevel=2)
    return False
  os.environ["XLA_PYTHON_CLIENT_PREALLOCATE"] = "false"
  return True


def _raise_if_out_of_memory(e: RuntimeError, phase: str, size: int) -> None:
  """An allocation failure inside a phase (MuJoCo Warp's, which JAX reports as an FFI callback
  error) raised again as a MemoryError that says what JAX holds and what to do about it."""
  lines = [line for line in str(e).splitlines() if "Failed to allocate" in line]
  if not lines:
    return
  fraction = os.environ.get("XLA_PYTHON_CLIENT_MEM_FRACTION")
  why = ""
  if jax.default_backend() == "gpu" and not _preallocation_off():
    held = f"XLA_PYTHON_CLIENT_MEM_FRACTION={fraction}" if fraction else "75 %, its default"
    why = (f"JAX preallocated its share of the GPU's memory ({held}); set XLA_PYTHON_CLIENT_PREALLOCATE=false "
           "before starting Python, or ")
  raise MemoryError(f"the {phase} phase at batch {size} could not allocate memory: {why}lower the batch size "
                    f"(job.batch_size / --batch-size). The error: {lines[0].strip()[:300]}") from e


def make_warp_trial(tm: TrialModel, batch: int, contacts_per_grasp: int = CONTACTS_PER_GRASP,
                    rows_per_grasp: int = ROWS_PER_GRASP) -> MjxTrial:
  """The trial model on MJX-Warp as an ``MjxTrial`` whose data templates hold ``batch`` worlds'
  contact pool (``batch * contacts_per_grasp`` slots) and ``rows_per_grasp`` constraint rows."""
  if not _warp_available():
    raise ImportError("the Warp backend needs the warp-lang package: pip install 'dggn_jax[warp]' "
                      "(or pip install warp-lang==1.18.0, the version mujoco-mjx 3.17 pins)")
  if batch < 1 or contacts_per_grasp < 1 or rows_per_grasp < 1:
    raise ValueError(f"batch, contacts_per_grasp and rows_per_grasp must be >= 1, got "
                     f"{batch}, {contacts_per_grasp}, {rows_per_grasp}")
  quiet_warp()  # before put_model starts Warp
  s = tm.settings

  def put(m):
    with WARP_HOST_LOCK:  # MJX builds on Warp's CPU device, switching Warp's default device
      return _put(m)

  def _put(m):
    try:
      model = mjx.put_model(m, impl="warp", **_graph_mode(jax.default_backend()))
    except AttributeError as e:  # an MjModel field that this mujoco-mjx expects is not there
      raise ImportError(f"mujoco-mjx {package_version('mujoco-mjx')}'s Warp backend does not work with "
                        f"mujoco {package_version('mujoco')} ({e}); install a matching pair, e.g. "
                        "pip install 'dggn_jax[warp]' (mujoco 4.1 with mujoco-mjx 4.1)") from e
    # MuJoCo Warp prints a line per world and step when the solver stops at its iteration limit,
    # which the labelling preset's 10 iterations do by design; the overflows that would make
    # labels wrong (contacts, constraint rows) stay reported and are checked here as well.
    opt = model.opt.replace(_impl=model.opt._impl.replace(warn_overflow=quiet_overflow()))
    return (model.replace(opt=opt),
            mjx.make_data(m, impl="warp", naconmax=int(batch * contacts_per_grasp),
                          njmax=int(rows_per_grasp)))

  model, data0 = put(tm.mj_model)
  check, check_data0 = (model, data0) if tm.check_model is tm.mj_model else put(tm.check_model)
  ngeom = tm.mj_model.ngeom
  return MjxTrial(
      model=model, data0=data0, check_model=check, check_data0=check_data0,
      gripper_qposadr=tm.gripper_qposadr, object_qposadr=tm.object_qposadr,
      finger_geoms=tuple(tm.finger_geoms),
      object_geom_mask=tuple(bool(g in tm.object_geoms) for g in range(ngeom)),
      gripper_geom_mask=tuple(bool(g in tm.gripper_geoms) for g in range(ngeom)),
      finger_travel=float(tm.gripper.finger_travel), close_steps=int(s.close_steps),
      lift_steps=int(s.lift_steps), hold_steps=int(s.hold_steps), lift_height=float(s.lift_height),
      min_object_rise=float(s.min_object_rise), collision_depth=float(s.collision_depth),
      max_speed=float(s.max_speed), merged=False, early_exit=bool(s.early_exit))


def _pool(d):
  """(slots in use, dist, geom pairs, world ids, pool size) of a batched Warp data's contact pool."""
  impl = d._impl
  return impl.nacon.reshape(-1)[0], impl.contact__dist, impl.contact__geom, impl.contact__worldid, \
      impl.contact__dist.shape[0]


def _per_world(d, hit: jax.Array, batch: int) -> jax.Array:
  """(batch,) bool: some slot in use of world w has ``hit`` (a (naconmax,) bool of the pool)."""
  n, _, _, world, size = _pool(d)
  hit = hit & (jnp.arange(size) < n)
  return jnp.zeros(batch, bool).at[world].max(hit)


def _pads_touch_object(mt: MjxTrial, d, batch: int) -> jax.Array:
  _, dist, geom, _, _ = _pool(d)
  return (_per_world(d, pad_object_contacts(mt, dist, geom, mt.finger_geoms[0]), batch)
          & _per_world(d, pad_object_contacts(mt, dist, geom, mt.finger_geoms[1]), batch))


def _usage(d) -> jax.Array:
  """(2,) int: pool slots the step asked for (all worlds), most constraint rows of a world."""
  return jnp.stack([_pool(d)[0], jnp.max(d._impl.nefc)]).astype(jnp.int32)


def _with_world(mt: MjxTrial, w: dict | None) -> MjxTrial:
  """``mt`` with one grasp's model fields (``w["model"]``, ``w["check"]``: batched Model fields and
  ``qpos0``, see ``group_trial_model``); ``mt`` itself when ``w`` is None. Under ``vmap`` the fields
  carry the grasp axis, which MJX-Warp passes on as per-world Model fields."""
  if w is None:
    return mt

  def put(m, f):
    return m.replace(**{k: v for k, v in f.items() if k != "qpos0"})

  return dataclasses.replace(mt, model=put(mt.model, w["model"]), check_model=put(mt.check_model, w["check"]),
                             data0=mt.data0.replace(qpos=w["model"]["qpos0"]),
                             check_data0=mt.check_data0.replace(qpos=w["check"]["qpos0"]))


def _per_grasp(world):
  """(tables, index) -> each grasp's rows of the tables (None: a one-object trial)."""
  if world is None:
    return None
  tables, idx = world
  return jax.tree.map(lambda t: t[idx], tables)


def _placement(mt: MjxTrial, actions, world=None):
  finite, d = jax.vmap(lambda a, w: placed_check(_with_world(mt, w), a))(actions, _per_grasp(world))
  _, dist, geom, _, _ = _pool(d)
  in_collision = _per_world(d, gripper_penetrations(mt, dist, geom), actions.shape[0])
  return {"finite": finite, "in_collision": in_collision}, _usage(d)


def _close(mt: MjxTrial, actions, world=None):
  d, ok, peak = jax.vmap(lambda a, w: closed(_with_world(mt, w), a, _usage))(actions, _per_grasp(world))
  out = {k: getattr(d, k) for k in _CARRIED}
  out.update(ok=ok, engaged=_pads_touch_object(mt, d, actions.shape[0]))
  return out, jnp.max(peak, 0)


def _lift(mt: MjxTrial, inputs, world=None):
  def one(x, w):
    return lifted(_with_world(mt, w), x["action"], TrialState(**{k: x[k] for k in STATE_FIELDS}), _usage)

  d, ok, rise, peak = jax.vmap(one)(inputs, _per_grasp(world))
  held = _pads_touch_object(mt, d, inputs["action"].shape[0])
  return {"ok": ok, "held": held, "rise": rise}, jnp.max(peak, 0)


def _full(run, actions: list[np.ndarray], mt: MjxTrial) -> list[dict]:
  """Per scene, the full trial's results: every grasp runs every phase (no early exit)."""
  placed = run("placement", [{"action": a} for a in actions])
  closed = run("close", [{"action": a} for a in actions])
  lifted = run("lift", [{"action": a, **{k: c[k] for k in STATE_FIELDS}} for a, c in zip(actions, closed)])
  out = []
  for p, lf in zip(placed, lifted):
    res = outcome(mt, p["finite"], p["in_collision"], lf["ok"], lf["held"], lf["rise"])
    out.append({k: np.asarray(getattr(res, k)) for k in RESULT_FIELDS})
  return out


# One jitted program per phase for the process: trials whose models have the same structure and
# array shapes (e.g. two scenes of one object, or the planner's and the labeller's trial of a
# scene) share the compiled programs.
_PHASES = {"placement": jax.jit(_placement), "close": jax.jit(_close), "lift": jax.jit(_lift)}


MIN_BATCH = 128  # the smallest batch a phase's last, partial batch is run at (see WarpLabeller)


def batch_sizes(batch_size: int, min_batch: int) -> list[int]:
  """The batch sizes a WarpLabeller runs: min_batch * 2**k below batch_size, and batch_size."""
  sizes, b = [], max(1, min(int(min_batch), int(batch_size)))
  while b < batch_size:
    sizes.append(b)
    b *= 2
  return sizes + [int(batch_size)]


class WarpLabeller:
  """Labels actions (N, 6) of one trial model on MJX-Warp in batches of at most ``batch_size``.

  The drop-in peer of ``label.BatchLabeller`` (same call, same result fields). With
  ``TrialSettings.early_exit`` each phase's batches hold only the undecided grasps (``multi.
  _staged``); without it every grasp runs every phase. A phase runs full batches and then its
  remainder in the smallest of ``batch_sizes(batch_size, min_batch)`` that holds it (padded:
  parked actions, or copies of the first state), so a scene's few hundred grasps that are still
  undecided after placement do not pay for a whole batch; each size is one compiled program per
  phase (and one contact pool: ``contacts_per_grasp`` slots per grasp of the batch). ``log``
  records per call the grasps each phase simulated and the fullest the pool and rows got.
  """

  def __init__(self, tm: TrialModel, batch_size: int, contacts_per_grasp: int = CONTACTS_PER_GRASP,
               rows_per_grasp: int = ROWS_PER_GRASP, min_batch: int = MIN_BATCH):
    if batch_size < 1 or min_batch < 1:
      raise ValueError(f"batch_size and min_batch must be >= 1, got {batch_size}, {min_batch}")
    leave_gpu_memory_to_warp()
    self.batch_size = int(batch_size)
    self.contacts_per_grasp, self.rows_per_grasp = int(contacts_per_grasp), int(rows_per_grasp)
    self.sizes = batch_sizes(self.batch_size, min_batch)
    self._tm = tm
    self._trials: dict[int, MjxTrial] = {}
    self._trial(self.batch_size)  # built now: a bad model or a missing warp-lang fails here
    self._fns = _PHASES
    self._compiled: dict = {}  # (phase, size) -> its program compiled ahead (compile_phases)
    self.log: list[dict] = []
    self.kernels: dict | None = None  # what warm_up's kernel compile did

  @property
  def trial(self) -> MjxTrial:
    """The trial at the full batch size."""
    return self._trial(self.batch_size)

  def _trial(self, size: int) -> MjxTrial:
    """The trial whose data templates hold a contact pool for ``size`` grasps (built once)."""
    if size not in self._trials:
      self._trials[size] = make_warp_trial(self._tm, size, self.contacts_per_grasp, self.rows_per_grasp)
    return self._trials[size]

  @staticmethod
  def _pad(phase: str, x, n: int, size: int):
    """A batch of ``n`` < size inputs filled up: parked actions, or copies of the first state."""
    extra = size - n
    if phase != "lift":
      return np.concatenate([x, _parked(extra)])
    return {k: np.concatenate([v, np.repeat(v[:1], extra, 0)]) for k, v in x.items()}

  def _empty(self, phase: str) -> dict:
    """Zero-length outputs of ``phase`` (what a phase with no grasps left returns)."""
    acts = jax.ShapeDtypeStruct((self.batch_size, 6), jnp.float32)
    x = acts
    if phase == "lift":
      closed, _ = jax.eval_shape(self._fns["close"], self.trial, acts)
      x = {"action": acts, **{k: closed[k] for k in STATE_FIELDS}}
    res, _ = jax.eval_shape(self._fns[phase], self.trial, x)
    return {k: np.zeros((0,) + tuple(v.shape[1:]), v.dtype) for k, v in res.items()}

  def _run(self, phase: str, inputs: list[dict]) -> list[dict]:
    """``multi._staged``'s runner: ``phase`` on each scene's inputs, in padded batches."""
    return [self._phase(phase, x) for x in inputs]

  def _phase(self, phase: str, x: dict, world: np.ndarray | None = None) -> dict:
    """``phase`` on inputs ``x`` in padded batches; ``world``: each grasp's row of the group's
    tables (``WarpGroupLabeller``), None for a one-object trial."""
    keys = ("action",) + STATE_FIELDS if phase == "lift" else None
    n = len(x["action"])
    parts = []
    for i in range(0, n, self.batch_size):
      if keys:
        chunk = {k: np.asarray(x[k])[i:i + self.batch_size] for k in keys}
      else:
        chunk = np.asarray(x["action"], np.float32)[i:i + self.batch_size]
      m = min(self.batch_size, n - i)
      size = next(b for b in self.sizes if b >= m)
      if m < size:
        chunk = self._pad(phase, chunk, m, size)
      rows = None
      if world is not None:  # padding runs as the chunk's first grasp's object
        idx = world[i:i + self.batch_size]
        rows = (self._tables, np.concatenate([idx, np.repeat(idx[:1], size - m)]).astype(np.int32))
      fn = self._compiled.get((phase, size), self._fns[phase])  # compiled ahead, or jitted now
      try:
        res, peak = fn(self._trial(size), chunk, rows)
        peak = [int(v) for v in np.asarray(peak)]  # waits for the phase: its errors surface here
      except RuntimeError as e:
        _raise_if_out_of_memory(e, phase, size)
        raise
      self._runs[phase] = self._runs.get(phase, 0) + size
      self._check_room(phase, size, *peak)
      parts.append({k: np.asarray(v)[:m] for k, v in res.items()})
    self._counts[phase] = self._counts.get(phase, 0) + n
    return {k: np.concatenate([p[k] for p in parts]) for k in parts[0]} if parts else self._empty(phase)

  def _check_room(self, phase: str, size: int, slots: int, rows: int) -> None:
    pool = size * self.contacts_per_grasp
    self._peak = (max(self._peak[0], slots), max(self._peak[1], rows))
    if slots > pool or rows >= self.rows_per_grasp:
      raise RuntimeError(
          f"MuJoCo Warp ran out of room in the {phase} phase: {slots} contacts for {pool} pool "
          f"slots (batch {size} x contacts_per_grasp {self.contacts_per_grasp}), "
          f"{rows} constraint rows in one grasp for rows_per_grasp {self.rows_per_grasp}. "
          f"Dropped contacts or rows would give wrong labels: raise the one that ran out "
          f"(WarpLabeller arguments) and run again.")

  def __call__(self, actions: np.ndarray) -> dict[str, np.ndarray]:
    return self._label([_checked(actions)], self._run)[0]

  def sizes_for(self, n: int) -> list[int]:
    """The batch sizes a phase on ``n`` grasps runs at: the full batch while ``n`` fills it, and the
    smallest of ``sizes`` that holds the remainder."""
    n = int(n)
    out = [self.batch_size] if n >= self.batch_size else []
    rest = n % self.batch_size
    return out + ([next(b for b in self.sizes if b >= rest)] if rest else [])

  def _abstract(self, phase: str, size: int) -> tuple:
    """(inputs, group rows) of ``phase`` at batch ``size`` as shapes, for compiling ahead."""
    acts = jax.ShapeDtypeStruct((size, 6), jnp.float32)
    rows = (self._tables, jax.ShapeDtypeStruct((size,), jnp.int32)) if hasattr(self, "_tables") else None
    if phase != "lift":
      return acts, rows
    closed, _ = jax.eval_shape(self._fns["close"], self._trial(size), acts, rows)
    return {"action": acts, **{k: closed[k] for k in STATE_FIELDS}}, rows

  def compile_phases(self, phase_sizes) -> float:
    """Compiles the program of each (phase, batch size) in ``phase_sizes`` now (XLA's ahead-of-time
    compile: nothing runs, on the GPU or in Warp), which the labelling then calls without tracing
    or compiling; returns the seconds it took. Threads may compile different labellers' programs
    side by side, but not beside a labeller that is labelling (its Warp graph captures admit no
    other work on the GPU)."""
    t0 = time.perf_counter()
    for phase, size in phase_sizes:
      if (phase, size) not in self._compiled:
        trial = self._trial(int(size))
        with WARP_HOST_LOCK:  # tracing numbers Warp's FFI calls (see WARP_HOST_LOCK)
          x, rows = self._abstract(phase, int(size))
          lowered = self._fns[phase].lower(trial, x, rows)
        self._compiled[phase, size] = lowered.compile()  # XLA's compile: beside other threads'
    return time.perf_counter() - t0

  def warm_up(self, grasps: int | None = None) -> float:
    """Compiles MuJoCo Warp's kernels of the trial side by side (``warp_kernels.compile_kernels``,
    in a thread) and meanwhile the programs a labelling of ``grasps`` grasps (default: a full
    batch) starts with: the placement at every size it runs (``sizes_for``), the close and lift
    at the size the grasps first run at. On a bare GPU machine that is the larger part of a first
    call (kernels loaded one by one as launched; docs/performance.md). ``dggn label`` does it in a thread while the seeds are sampled. Nothing
    runs; returns the seconds it took (``kernels``: what the kernel compile did)."""
    import threading
    t0 = time.perf_counter()
    n = self.batch_size if grasps is None else max(1, int(grasps))
    models = list(dict.fromkeys([self._tm.mj_model, self._tm.check_model]))
    first = self.sizes_for(n)[0]
    phases = [("placement", b) for b in self.sizes_for(n)] + [("close", first), ("lift", first)]
    # a group's Model fields given per grasp (qpos0 goes to the data): MJX passes them batched
    batched = tuple(f for f in WORLD_FIELDS if f != "qpos0") if hasattr(self, "_tables") else ()
    box: dict = {}

    def kernels():  # at each batch size (a group's broadphase kernel is generated for its size)
      try:
        box["kernels"] = compile_kernels(models, [b for _, b in phases], self.contacts_per_grasp,
                                         self.rows_per_grasp, batched=batched)
      except BaseException as e:  # noqa: BLE001 - raised below, in the calling thread
        box["error"] = e

    thread = threading.Thread(target=kernels, name="dggn-warp-kernels", daemon=True)
    thread.start()
    self.compile_phases(phases)
    thread.join()
    if "error" in box:
      raise box["error"]
    self.kernels = box["kernels"]
    return time.perf_counter() - t0

  def close(self) -> None:
    """Frees what this labeller holds on the GPU: its data templates and every captured graph
    with its staging buffers (``release_warp_graphs``; they are per process, so another live
    labeller's calls capture again). A closed labeller builds its templates again if called."""
    self._trials.clear()
    self._compiled.clear()
    release_warp_graphs()

  def __enter__(self):
    return self

  def __exit__(self, *exc) -> None:
    self.close()

  def _label(self, actions: list[np.ndarray], run) -> list[dict]:
    """Per scene, the trial's results: phase by phase with ``run`` (early exit or not); logged."""
    self._counts, self._runs, self._peak = {}, {}, (0, 0)
    t0 = time.perf_counter()
    res = (_staged if self.trial.early_exit else _full)(run, actions, self.trial)
    self.log.append({"grasps": sum(len(a) for a in actions), "simulated": dict(self._counts),
                     "batched": dict(self._runs), "peak_contacts": self._peak[0],
                     "pool_slots": self.batch_size * self.contacts_per_grasp,
                     "peak_rows_per_grasp": self._peak[1], "rows_per_grasp": self.rows_per_grasp,
                     "seconds": time.perf_counter() - t0})
    return res


def _parked(n: int) -> np.ndarray:
  """(n, 6) float32: the parked action (touches nothing), n times."""
  return np.repeat(np.array(PARK_ACTION, np.float32)[None], n, 0)


def _checked(actions) -> np.ndarray:
  actions = np.asarray(actions, np.float32)
  if actions.ndim != 2 or actions.shape[1] != 6:
    raise ValueError(f"actions must be (N, 6), got {actions.shape}")
  return actions


# Where a group model parks the pieces of the objects a grasp is not about, in the object's frame:
# 50 m from it, beyond every bounding box of the gripper; and their bounding radius in that grasp,
# negative, so that MuJoCo Warp's plane filter (centre distance <= radius + margins) drops their
# pairs with the table in any orientation of the object (tipped over, the parked pieces would
# otherwise be under the infinite plane). Their gripper pairs fail the box filter.
PARK_OFFSET = (0.0, 0.0, 50.0)
PARK_RBOUND = -1000.0
# The per-grasp Model fields of a group (MuJoCo Warp takes them batched): what differs between the
# one-object models of the group's scenes besides their meshes (the object body's mass and inertia,
# the dofs' and bodies' inverse weights, the resting pose qpos0, the pieces' pose and friction).
WORLD_FIELDS = ("geom_pos", "geom_rbound", "geom_friction", "body_mass", "body_inertia", "body_ipos", "body_iquat",
                "body_invweight0", "body_subtreemass", "dof_invweight0", "qpos0")
GROUP_OBJECTS = 16  # distinct objects per group model (dggn label --backend warp)


def asset_key(asset) -> tuple:
  """What makes two assets one object of a group model: name and collision pieces."""
  import hashlib
  h = hashlib.sha1()
  for p in asset.pieces:
    h.update(np.ascontiguousarray(p, np.float64).tobytes())
  return asset.name, h.hexdigest()


def group_scenes(assets: list) -> list[list[int]]:
  """Scene indices in groups for ``WarpGroupLabeller``: consecutive scenes, a new group when one
  would hold more than ``GROUP_OBJECTS`` distinct objects."""
  groups, keys = [], set()
  for i, asset in enumerate(assets):
    key = asset_key(asset)
    if not groups or key not in keys and len(keys) == GROUP_OBJECTS:
      groups.append([])
      keys = set()
    keys.add(key)
    groups[-1].append(i)
  return groups


def group_trial_model(tms: list[TrialModel], assets: list) -> tuple[TrialModel, dict]:
  """One trial model for the scenes ``tms`` (their objects ``assets``): the object body holds the
  pieces of every distinct object (``asset_key``), and per scene a row of per-grasp Model fields
  (``WORLD_FIELDS`` of its own model and check model) that poses its object's pieces as its own
  model does and parks the others at ``PARK_OFFSET``. A grasp run with its scene's row is the
  grasp of that scene's own model (tested: the same labels and rises); the group compiles once.
  Returns (group TrialModel, {"model": {field: (S, ...)}, "check": {...}})."""
  import mujoco
  from dggn_jax.objects.asset import ObjectAsset
  from dggn_jax.sim.model import _index, compile_trial_models
  if not tms or len(tms) != len(assets):
    raise ValueError(f"need one asset per trial model, got {len(tms)} and {len(assets)}")
  keys = [asset_key(a) for a in assets]
  distinct = dict(zip(keys, assets))
  first = list(distinct.values())
  start = dict(zip(distinct, np.cumsum([0] + [len(a.pieces) for a in first[:-1]])))
  settings, gripper = tms[0].settings, tms[0].gripper
  if any(t.settings != settings or t.gripper != gripper for t in tms):
    raise ValueError("a group's scenes must share trial settings and gripper")
  group = ObjectAsset(name="group", category="group", visual_vertices=first[0].visual_vertices,
                      visual_faces=first[0].visual_faces, pieces=tuple(p for a in first for p in a.pieces),
                      mass=first[0].mass)
  pose = tms[0].settled_pose
  # no fillers (piece_bins): the group's shape is its own
  model, check = compile_trial_models(group, pose, gripper, settings.replace(piece_bins=()))
  gtm = dataclasses.replace(_index(model, check, gripper, settings, pose), settled_pose=pose)
  obj = np.asarray(gtm.object_geoms)
  if len(obj) != len(group.pieces):
    raise ValueError(f"group model has {len(obj)} object geoms for {len(group.pieces)} pieces")

  def row(single: mujoco.MjModel, own_geoms, g: mujoco.MjModel, asset, key) -> dict:
    mine = obj[start[key]:start[key] + len(asset.pieces)]
    theirs = np.asarray(own_geoms[:len(asset.pieces)])  # the asset's pieces come first (fillers after)
    if g.nbody != single.nbody or g.nv != single.nv or g.nq != single.nq:
      raise ValueError(f"{asset.name}: the group model's bodies/dofs differ from the scene's model")
    if not np.allclose(g.geom_pos[mine], single.geom_pos[theirs], atol=1e-6):
      raise ValueError(f"{asset.name}: its pieces sit elsewhere in the group model than in its own")
    gp, gr, gf = g.geom_pos.copy(), g.geom_rbound.copy(), g.geom_friction.copy()
    gp[obj], gr[obj] = PARK_OFFSET, PARK_RBOUND
    gp[mine], gr[mine], gf[mine] = single.geom_pos[theirs], single.geom_rbound[theirs], single.geom_friction[theirs]
    out = {"geom_pos": gp, "geom_rbound": gr, "geom_friction": gf}
    out.update({f: getattr(single, f).copy() for f in WORLD_FIELDS if f not in out})
    return {k: np.asarray(v, np.float32) for k, v in out.items()}

  rows = {"model": [row(t.mj_model, t.object_geoms, model, a, k) for t, a, k in zip(tms, assets, keys)],
          "check": [row(t.check_model, t.object_geoms, check, a, k) for t, a, k in zip(tms, assets, keys)]}
  return gtm, {k: {f: np.stack([r[f] for r in v]) for f in WORLD_FIELDS} for k, v in rows.items()}


class WarpGroupLabeller(WarpLabeller):
  """Labels the grasps of many scenes on one MJX-Warp model (``group_trial_model``): one compile
  for the group instead of one per object, and batches filled with grasps of every scene."""

  def __init__(self, tms: list[TrialModel], assets: list, batch_size: int, **kw):
    gtm, tables = group_trial_model(tms, assets)
    super().__init__(gtm, batch_size, **kw)
    self._tables = jax.device_put(tables)
    self._num_scenes = len(tms)

  def __call__(self, scenes: list[int], actions: list[np.ndarray]) -> list[dict]:
    """Per scene ``scenes[j]`` (an index into the group's trial models), the results of
    ``actions[j]``."""
    actions = [_checked(a) for a in actions]
    scenes = np.asarray(scenes, np.int32)
    if len(scenes) != len(actions):
      raise ValueError(f"{len(scenes)} scenes for {len(actions)} action sets")
    if not actions:
      return []
    if scenes.min() < 0 or scenes.max() >= self._num_scenes:
      raise ValueError(f"scene indices must be in [0, {self._num_scenes}), got {scenes.tolist()}")

    def run(phase, inputs):
      n = [len(x["action"]) for x in inputs]
      cat = {k: np.concatenate([np.asarray(x[k]) for x in inputs]) for k in inputs[0]}
      out = self._phase(phase, cat, np.repeat(scenes, n))
      cuts = np.cumsum(n)[:-1]
      return [dict(zip(out, parts)) for parts in zip(*(np.split(v, cuts) for v in out.values()))]

    return self._label(actions, run)
