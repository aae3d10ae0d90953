"""One config builds both outcome models, so the ablation is exactly "with vs without geometry"."""

from __future__ import annotations

import dataclasses

from dggn_jax import configs
from dggn_jax.geometry import VoxelGrid
from dggn_jax.rig import DEFAULT_GRID, DEFAULT_GRIPPER_CAMERA, GripperCameraSpec
from dggn_jax.sim.gripper import GripperSpec


# Fields added after checkpoints were first written, with the value every config stored before
# them had: ``to_dict`` leaves a field out at that value and ``from_dict`` fills it in, so older
# checkpoints, caches and hashes still match. (pregrasp's default has changed since: "gripper".)
_ADDED_LATER = {"action_frame": "world", "pregrasp": "scene", "gripper": {  # the hand before [gripper]
    "max_opening": 0.08, "finger_length": 0.05, "finger_width": 0.02, "finger_thickness": 0.012,
    "palm_size": [0.2, 0.06, 0.05], "palm_mass": 0.6, "finger_mass": 0.05, "finger_force": 40.0,
    "finger_kp": 2000.0, "finger_damping": 100.0, "pad_friction": 0.8, "weld_solref": [0.01, 1.0]}}


@dataclasses.dataclass(frozen=True)
class ModelConfig:
  """Architecture of the shape network (encoder -> identity -> 3D decoder) and outcome network.

  ``use_geometry=False`` is the paper's baseline CNN: the outcome network without the shape
  encoder/decoder and the local projection. Everything else is identical.
  """
  use_geometry: bool = True
  image_size: int = 128
  identity_dim: int = 768  # the paper's bottleneck ("identity units")
  shape_widths: tuple[int, ...] = (32, 64, 128, 256, 256)
  decoder_base: int = 4  # the decoder starts from base^3 cells and doubles to the grid resolution
  # Decoder channels: widths[0] at base^3 (the fully connected layer's output), widths[i] after the
  # i-th up-convolution; a last one writes the 1-channel occupancy at the grid resolution.
  decoder_widths: tuple[int, ...] = (128, 64, 32)
  state_widths: tuple[int, ...] = (32, 64, 128, 256, 256)
  state_dim: int = 256
  local_widths: tuple[int, ...] = (32, 64, 128)
  local_dim: int = 128
  hidden_dim: int = 256
  # Frame of the action features the outcome network's state encoder sees: "world" (the grasp
  # pose as labelled) or "camera" (the grasp pose in the frame of the view the image was taken
  # from, i.e. where the gripper is relative to what the image shows). Outcome network only.
  action_frame: str = "world"
  # What the state encoder sees of the grasp: "gripper" (the paper's pre-grasp image: the open
  # gripper drawn into the static scene's RGBD at its pose, ``dggn_jax.pregrasp``) or "scene" (the
  # static scene alone, the grasp only as the action vector; the default before, see
  # experiments/pregrasp.py for what it changes). The action vector is given in both.
  pregrasp: str = "gripper"
  num_samples: int = 64  # projector samples per ray
  depth_mode: str = "blend"  # projector depth used in the shape loss ("hard", "blend", "expected")
  projector_impl: str = "xla"  # "pallas" on GPU
  dtype: str = "float32"  # compute dtype of convolutions ("bfloat16" for mixed precision)
  grid: dict = dataclasses.field(default_factory=DEFAULT_GRID.to_dict)
  gripper_camera: dict = dataclasses.field(default_factory=DEFAULT_GRIPPER_CAMERA.to_dict)
  # The hand the grasps were labelled with (``GripperSpec.to_dict()``), which ``pregrasp="gripper"``
  # draws into the image. A recipe sets it once, in its [gripper] section, for labelling, planning
  # and the model alike.
  gripper: dict = dataclasses.field(default_factory=GripperSpec().to_dict)

  def __post_init__(self):
    # every field present, lists as stored JSON has them: one hand, one dict (and one hash)
    object.__setattr__(self, "gripper", GripperSpec.from_dict(dict(self.gripper)).to_dict())
    res = self.voxel_grid.resolution
    if self.decoder_base * 2 ** len(self.decoder_widths) != res:
      raise ValueError(f"decoder_base {self.decoder_base} x 2^{len(self.decoder_widths)} must equal the "
                       f"grid resolution {res}")
    for name in ("shape_widths", "state_widths"):  # the image encoders halve the image len + 1 times
      step = 2 ** (len(getattr(self, name)) + 1)
      if self.image_size < step or self.image_size % step:
        raise ValueError(f"image_size {self.image_size} must be a multiple of {step} (at least {step} px): the "
                         f"{name} encoder halves the image {len(getattr(self, name)) + 1} times; render e.g. "
                         f"{max(step, self.image_size // step * step)} px images (recipe [render] and [model] "
                         f"image_size), or give {name} fewer entries")
    if self.depth_mode not in ("hard", "blend", "expected"):
      raise ValueError(f"depth_mode must be hard, blend or expected, got {self.depth_mode!r}")
    if self.action_frame not in ("world", "camera"):
      raise ValueError(f"action_frame must be world or camera, got {self.action_frame!r}")
    if self.pregrasp not in ("scene", "gripper"):
      raise ValueError(f"pregrasp must be scene or gripper, got {self.pregrasp!r}")
    if self.dtype not in ("float32", "bfloat16"):
      raise ValueError(f"dtype must be float32 or bfloat16, got {self.dtype!r}")

  @property
  def voxel_grid(self) -> VoxelGrid:
    return VoxelGrid.from_dict(self.grid)

  @property
  def gripper_spec(self) -> GripperCameraSpec:
    return GripperCameraSpec.from_dict(self.gripper_camera)

  @property
  def hand(self) -> GripperSpec:
    """The gripper (``sim.gripper.GripperSpec``) that ``pregrasp="gripper"`` draws."""
    return GripperSpec.from_dict(self.gripper)

  def shape_part(self) -> "ModelConfig":
    """This config with ``use_geometry`` on and the outcome network's input options
    (``_ADDED_LATER``) at their earlier values: what keys a shape network's checkpoint (its stage
    state also holds the outcome parameters, so the outcome network's sizes stay in it; only the
    fields that change no parameter are dropped)."""
    return dataclasses.replace(self, use_geometry=True, **_ADDED_LATER)

  def to_dict(self) -> dict:
    """All fields, except those added after checkpoints were first written (``_ADDED_LATER``) while
    they hold the value configs had before them: so older checkpoints' configs still match."""
    return {k: v for k, v in dataclasses.asdict(self).items() if not (k in _ADDED_LATER and v == _ADDED_LATER[k])}

  @classmethod
  def from_dict(cls, d: dict) -> "ModelConfig":
    """A stored config (``to_dict``): a later field it lacks takes the value it had before it existed."""
    return configs.from_dict(cls, {**_ADDED_LATER, **d}, "model config")
