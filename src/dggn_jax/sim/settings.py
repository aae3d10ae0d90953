"""Every knob of the grasp trial in one frozen dataclass (recorded in each shard's metadata).

The defaults are the *reference settings*: MuJoCo's own defaults (2 ms timestep, Newton solver,
100 iterations, 50 line-search iterations, pyramidal cones, no contact caps). C MuJoCo at these
settings is the ground truth that every faster MJX setting is measured against (``benchmarks/
bench_label.py`` reports the agreement). ``LABEL_SETTINGS`` is the faster preset the labelling
job uses; it was kept only after it agreed with the reference (numbers in the benchmark JSON).
"""

from __future__ import annotations

import dataclasses
import math

import mujoco

# Who runs the trial: MJX-JAX ("mjx"), C MuJoCo ("mujoco"), MJX's Warp implementation ("warp").
BACKENDS = ("mjx", "mujoco", "warp")
# The model numeric (ours, not MJX's) that carries max_plane_pairs to dggn_jax.sim.collide.
PLANE_PAIRS = "dggn_max_plane_pairs"
_SOLVERS = {"newton": mujoco.mjtSolver.mjSOL_NEWTON, "cg": mujoco.mjtSolver.mjSOL_CG}
_CONES = {"pyramidal": mujoco.mjtCone.mjCONE_PYRAMIDAL, "elliptic": mujoco.mjtCone.mjCONE_ELLIPTIC}


@dataclasses.dataclass(frozen=True)
class TrialSettings:
  """Physics and protocol settings of one grasp trial (seconds, metres, steps).

  Protocol (paper appendix): place the open gripper at the pose, close for ``close_time``, lift the
  mocap target by ``lift_height`` along world +z over ``lift_time`` (smooth-step profile), hold it
  still for ``hold_time``, then check the outcome (see ``dggn_jax.sim.trial``). Phases are given
  in seconds so the timestep is a purely numerical knob; ``*_steps`` are derived.

  ``palm_contacts``: True simulates every gripper-object pair. False (a speed lever) keeps only
  the finger pads' contacts with the object in the dynamics; the palm is still checked at placement
  (``in_collision``), and finger-table / object-table contacts stay.

  ``early_exit``: True stops a trial once its label is decided, in MJX (the batched labellers
  compact the batch between phases, ``dggn_jax.sim.multi``) and in C alike: a pose that starts in
  collision is labelled failure without being simulated (exactly the label of the full trial),
  and a grasp whose two pads do not both touch the object when the close phase ends is labelled
  failure without being lifted (the full trial's ``held`` needs both pads on the object after
  the lift; measured against full trials in ``benchmarks/bench_label.py``). Trials cut short
  report ``held`` False and ``object_rise`` 0, and ``valid`` covers only the steps simulated.
  """
  timestep: float = 0.002
  solver: str = "newton"
  iterations: int = 100
  ls_iterations: int = 50
  cone: str = "pyramidal"
  close_time: float = 0.25
  lift_time: float = 0.40
  hold_time: float = 0.10
  lift_height: float = 0.15  # how far the hand rises (m)
  min_object_rise: float = 0.10  # success needs the object's frame to rise at least this much (m)
  collision_depth: float = 0.001  # a start pose penetrating deeper than this is in collision (m)
  max_speed: float = 20.0  # any |qvel| above this (m/s or rad/s) marks the trial exploded
  settle_steps: int = 500  # C MuJoCo steps that bring the static scene to rest before trials
  palm_contacts: bool = True
  # Stop simulating a trial once its label is decided (labelling speed; see the class docstring).
  early_exit: bool = False
  max_contact_points: int = -1  # MJX contact cap (numeric max_contact_points); -1 = none
  max_geom_pairs: int = -1  # MJX broad-phase cap per collision function; -1 = none
  # ours (dggn_jax.sim.collide, merged collisions only): a plane's pairs with the mesh pieces of
  # one shape class cut to the N whose bounding spheres reach lowest; -1 = none
  max_plane_pairs: int = -1
  # MJX compile sharing: an object with n collision pieces gets inert filler pieces up to the
  # smallest bin >= n (see dggn_jax.sim.model.add_filler_pieces), so objects of different piece
  # counts share one compiled trial. () = off. Physics are unchanged (fillers never touch).
  piece_bins: tuple = ()

  def __post_init__(self):
    bins = tuple(int(b) for b in self.piece_bins)
    if any(b < 1 for b in bins) or list(bins) != sorted(set(bins)):
      raise ValueError(f"TrialSettings.piece_bins must be increasing positive ints, got {self.piece_bins}")
    object.__setattr__(self, "piece_bins", bins)
    if not (math.isfinite(self.timestep) and 0 < self.timestep <= 0.01):
      raise ValueError(f"TrialSettings.timestep must be in (0, 0.01] s, got {self.timestep}")
    if self.solver not in _SOLVERS:
      raise ValueError(f"TrialSettings.solver must be one of {sorted(_SOLVERS)}, got {self.solver!r}")
    if self.cone not in _CONES:
      raise ValueError(f"TrialSettings.cone must be one of {sorted(_CONES)}, got {self.cone!r}")
    for name in ("iterations", "ls_iterations"):
      if int(getattr(self, name)) < 1:
        raise ValueError(f"TrialSettings.{name} must be >= 1, got {getattr(self, name)}")
    for name in ("close_time", "lift_time", "hold_time"):
      v = getattr(self, name)
      if not (math.isfinite(v) and v >= (0 if name == "hold_time" else self.timestep)):
        raise ValueError(f"TrialSettings.{name} must be finite and at least one step, got {v}")
    if int(self.settle_steps) < 0:
      raise ValueError(f"TrialSettings.settle_steps must be >= 0, got {self.settle_steps}")
    if not 0 < self.min_object_rise <= self.lift_height:
      raise ValueError("TrialSettings needs 0 < min_object_rise <= lift_height, got "
                       f"{self.min_object_rise} and {self.lift_height}")
    if self.lift_height < 0.10:
      raise ValueError(f"TrialSettings.lift_height must be >= 0.10 m, got {self.lift_height}")
    if not (self.collision_depth >= 0 and self.max_speed > 0):
      raise ValueError("TrialSettings needs collision_depth >= 0 and max_speed > 0")
    for name in ("max_contact_points", "max_geom_pairs", "max_plane_pairs"):
      v = int(getattr(self, name))
      if v == 0 or v < -1:
        raise ValueError(f"TrialSettings.{name} must be -1 (off) or >= 1, got {v}")

  def _steps(self, seconds: float) -> int:
    return int(round(seconds / self.timestep))

  @property
  def close_steps(self) -> int:
    return max(1, self._steps(self.close_time))

  @property
  def lift_steps(self) -> int:
    return max(1, self._steps(self.lift_time))

  @property
  def hold_steps(self) -> int:
    return self._steps(self.hold_time)

  @property
  def total_steps(self) -> int:
    return self.close_steps + self.lift_steps + self.hold_steps

  def apply(self, model: mujoco.MjModel) -> None:
    """Write the physics options into a compiled ``model`` (used by MJX and C alike)."""
    model.opt.timestep = self.timestep
    model.opt.solver = _SOLVERS[self.solver]
    model.opt.iterations = int(self.iterations)
    model.opt.ls_iterations = int(self.ls_iterations)
    model.opt.cone = _CONES[self.cone]

  def replace(self, **changes) -> "TrialSettings":
    return dataclasses.replace(self, **changes)

  def to_dict(self) -> dict:
    d = dataclasses.asdict(self)
    d["piece_bins"] = list(self.piece_bins)  # as JSON stores it (shard metadata compares equal)
    return d

  @classmethod
  def from_dict(cls, d: dict) -> "TrialSettings":
    unknown = set(d) - {f.name for f in dataclasses.fields(cls)}
    if unknown:
      raise ValueError(f"unknown TrialSettings fields {sorted(unknown)}")
    return cls(**d)


REFERENCE_SETTINGS = TrialSettings()
# The labelling preset. Measured with C MuJoCo against REFERENCE_SETTINGS on 1,800 grasps (box,
# 16-gon cylinder, 9-piece bowl; half near the seeds, half with the appendix's noise): 10 solver /
# line-search iterations and no palm contacts in the dynamics agreed on 100% of labels; 4 iterations
# 99.7%; a 4 ms or 5 ms timestep only 94% / 90%, so the timestep stays at 2 ms. Early exit:
# against the full trial at these settings, 4,799 of 4,800 labels equal over 12 generated objects
# (benchmarks/results/early_exit_cpu.json), with 3.3x fewer simulated steps per grasp.
LABEL_SETTINGS = TrialSettings(iterations=10, ls_iterations=10, palm_contacts=False, early_exit=True)
