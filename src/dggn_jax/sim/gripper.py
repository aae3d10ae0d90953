"""The parallel-jaw gripper, built with MjSpec: one source of truth for its dimensions.

Proportions follow a Franka Emika hand: 8 cm maximum opening, 5 cm fingers with flat 2 cm pads,
a 20 x 6 x 5 cm palm, about 0.7 kg.

Frames. The gripper body's frame *is* the grasp frame of ``dggn_jax.geometry``: origin midway between
the two pad faces at half the finger length, +z the approach direction (out of the palm towards the
object), +x the closing axis. So the 6-DOF action ``a`` places the gripper body at
``T_world_grasp = action_to_transform(a)`` directly.

Actuation. The gripper is a *free* body welded (equality ``weld``) to a mocap target; the trial moves
the target and the weld drags the hand, so friction at the pads is transmitted to the object (a
teleported mocap body transfers none). Each finger is a slide joint (0 = open, ``max_opening / 2`` =
closed) with a position actuator whose force is clamped to ``finger_force``. Joint damping sets the
free closing speed (about ``finger_force / finger_damping`` m/s). Gravity is compensated on the hand
(``gravcomp = 1``) so the weld carries only the object's load.

Contacts. Bits: table 1, object 2, gripper 4; a geom's ``contype`` is its own bit and its
``conaffinity`` the bits it touches, so gripper-gripper pairs never exist and only gripper-object,
gripper-table and object-table pairs are checked.
"""

from __future__ import annotations

import dataclasses
import numbers

import mujoco

from dggn_jax import configs

TABLE_BIT, OBJECT_BIT, GRIPPER_BIT = 1, 2, 4
GRAVITY = 9.81  # m/s^2, MuJoCo's default |opt.gravity|
GRIPPER_GROUP = 3  # geom group of the gripper (0-2 are the scene's, see dggn_jax.scene)
GRIPPER_BODY, TARGET_BODY = "gripper", "gripper_target"
FINGER_BODIES = ("finger_left", "finger_right")
FINGER_GEOMS = ("finger_left_pad", "finger_right_pad")
PALM_GEOM = "palm"
PALM_RGBA = (0.25, 0.25, 0.3, 1.0)
FINGER_RGBA = (0.7, 0.7, 0.75, 1.0)


def _is_number(v) -> bool:
  """A real number of any kind (Python or NumPy: np.float32 too), but not a bool."""
  return isinstance(v, numbers.Real) and not isinstance(v, bool)  # np.bool_ is no numbers.Real


@dataclasses.dataclass(frozen=True)
class GripperSpec:
  """Gripper dimensions (metres, kg, N). A dataset manifest records ``to_dict()``."""
  max_opening: float = 0.08  # distance between the pad faces when open
  finger_length: float = 0.05  # along the approach axis (z)
  finger_width: float = 0.02  # pad width, along y
  finger_thickness: float = 0.012  # along the closing axis (x)
  palm_size: tuple[float, float, float] = (0.20, 0.06, 0.05)  # full extents along x, y, z
  palm_mass: float = 0.6
  finger_mass: float = 0.05
  finger_force: float = 40.0  # force limit of each finger's actuator
  finger_kp: float = 2000.0  # position gain (N/m); saturates at finger_force beyond 2 cm error
  finger_damping: float = 100.0  # joint damping (N s/m): free closing speed ~ force / damping
  pad_friction: float = 0.8  # sliding friction; MuJoCo takes the max of the pair
  weld_solref: tuple[float, float] = (0.01, 1.0)  # time constant, damping ratio of the weld

  def __post_init__(self):
    positive = ("max_opening", "finger_length", "finger_width", "finger_thickness", "palm_mass",
                "finger_mass", "finger_force", "finger_kp", "finger_damping", "pad_friction")
    for name in positive:
      v = getattr(self, name)
      if not (_is_number(v) and v > 0 and v == v and v != float("inf")):
        raise ValueError(f"GripperSpec.{name} must be a positive finite number, got {v!r}")
    if len(self.palm_size) != 3 or not all(_is_number(s) and s > 0 for s in self.palm_size):
      raise ValueError(f"GripperSpec.palm_size must be three positive extents, got {self.palm_size}")
    if len(self.weld_solref) != 2 or not all(_is_number(s) and s > 0 for s in self.weld_solref):
      raise ValueError(f"GripperSpec.weld_solref must be (time constant, damping ratio) > 0, got {self.weld_solref}")
    # floats throughout: 60 and 60.0 are one hand, with one stored form and one hash
    for f in dataclasses.fields(self):
      v = getattr(self, f.name)
      object.__setattr__(self, f.name, tuple(float(x) for x in v) if isinstance(v, (tuple, list)) else float(v))
    if self.palm_size[0] < self.max_opening + 2 * self.finger_thickness:
      span = self.max_opening + 2 * self.finger_thickness
      raise ValueError(f"GripperSpec.palm_size[0] ({self.palm_size[0]} m) must span both open fingers, "
                       f"max_opening + 2 finger_thickness = {span:.4g} m: widen palm_size or narrow "
                       "max_opening")

  @property
  def finger_travel(self) -> float:
    """Stroke of each finger (m): its slide joint range is [0, finger_travel]."""
    return 0.5 * self.max_opening

  def max_held_mass(self, object_friction: float = 0.0) -> float:
    """The heaviest object (kg) the closed fingers can hold against gravity: two pads, each pressing
    with ``finger_force`` at friction max(pad, object) (MuJoCo takes the larger of a pair), hold at
    most 2 mu F / g. An upper bound: the lift's acceleration and a grip off the centre of mass need more."""
    return 2.0 * max(self.pad_friction, float(object_friction)) * self.finger_force / GRAVITY

  def to_dict(self) -> dict:
    d = dataclasses.asdict(self)
    d["palm_size"] = list(self.palm_size)
    d["weld_solref"] = list(self.weld_solref)
    return d

  @classmethod
  def from_dict(cls, d: dict) -> "GripperSpec":
    return configs.from_dict(cls, d, "GripperSpec")


def open_boxes(g: GripperSpec = GripperSpec()) -> list[tuple[str, tuple, tuple, tuple]]:
  """The open gripper's boxes in the grasp frame: (geom name, centre (3,), half extents (3,), rgba).

  Palm first, then the left and right finger pads at their open positions (joint position 0).
  ``add_gripper`` builds its geoms from these, and ``dggn_jax.pregrasp`` draws them into images.
  """
  palm = tuple(0.5 * s for s in g.palm_size)
  pad = (0.5 * g.finger_thickness, 0.5 * g.finger_width, 0.5 * g.finger_length)
  x = 0.5 * g.max_opening + 0.5 * g.finger_thickness
  return [(PALM_GEOM, (0.0, 0.0, -(0.5 * g.finger_length + palm[2])), palm, PALM_RGBA),
          (FINGER_GEOMS[0], (-x, 0.0, 0.0), pad, FINGER_RGBA),
          (FINGER_GEOMS[1], (x, 0.0, 0.0), pad, FINGER_RGBA)]


def add_gripper(spec: mujoco.MjSpec, gripper: GripperSpec = GripperSpec(), *,
                pos=(0.0, 0.0, 1.0), quat=(1.0, 0.0, 0.0, 0.0)) -> mujoco.MjsBody:
  """Add the welded free gripper and its mocap target to ``spec`` at pose (pos, quat); returns it.

  The fingers start open (joint position 0). Actuators: ``finger_left``, ``finger_right`` (ctrl is the
  target joint position, 0 = open, ``finger_travel`` = closed).
  """
  g = gripper
  contact = dict(contype=GRIPPER_BIT, conaffinity=TABLE_BIT | OBJECT_BIT, group=GRIPPER_GROUP)
  target = spec.worldbody.add_body(name=TARGET_BODY, mocap=True, pos=list(pos), quat=list(quat))
  del target
  hand = spec.worldbody.add_body(name=GRIPPER_BODY, pos=list(pos), quat=list(quat), gravcomp=1.0)
  hand.add_freejoint(name=f"{GRIPPER_BODY}_free")
  (_, palm_pos, palm_half, palm_rgba), *fingers = open_boxes(g)
  hand.add_geom(name=PALM_GEOM, type=mujoco.mjtGeom.mjGEOM_BOX, size=list(palm_half), pos=list(palm_pos),
                mass=g.palm_mass, friction=[g.pad_friction, 0.005, 0.0001], rgba=list(palm_rgba), **contact)
  for side, body_name, (geom_name, pos, half, rgba) in zip((-1.0, 1.0), FINGER_BODIES, fingers):
    finger = hand.add_body(name=body_name, pos=list(pos), gravcomp=1.0)
    finger.add_joint(name=body_name, type=mujoco.mjtJoint.mjJNT_SLIDE, axis=[-side, 0.0, 0.0],
                     range=[0.0, g.finger_travel], limited=mujoco.mjtLimited.mjLIMITED_TRUE,
                     damping=g.finger_damping, armature=0.01)
    finger.add_geom(name=geom_name, type=mujoco.mjtGeom.mjGEOM_BOX, size=list(half), mass=g.finger_mass,
                    friction=[g.pad_friction, 0.005, 0.0001], rgba=list(rgba), **contact)
    act = spec.add_actuator(name=body_name, target=body_name, trntype=mujoco.mjtTrn.mjTRN_JOINT,
                            forcerange=[-g.finger_force, g.finger_force],
                            forcelimited=mujoco.mjtLimited.mjLIMITED_TRUE,
                            ctrlrange=[0.0, g.finger_travel], ctrllimited=mujoco.mjtLimited.mjLIMITED_TRUE)
    act.set_to_position(kp=g.finger_kp)
  spec.add_equality(type=mujoco.mjtEq.mjEQ_WELD, name1=GRIPPER_BODY, name2=TARGET_BODY,
                    objtype=mujoco.mjtObj.mjOBJ_BODY, solref=list(g.weld_solref),
                    # anchor (3), relative position (3), relative quaternion (4), torquescale, and
                    # the trailing flag MuJoCo's compiler writes: identity relative pose.
                    data=[0.0] * 6 + [1.0, 0.0, 0.0, 0.0] + [1.0, 0.0])
  return hand
