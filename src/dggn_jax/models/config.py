"""One config builds both outcome models, so the ablation is exactly "with vs without geometry"."""

from __future__ import annotations

import dataclasses

from dggn_jax import configs
from dggn_jax.geometry import VoxelGrid
from dggn_jax.rig import DEFAULT_GRID, DEFAULT_GRIPPER_CAMERA, GripperCameraSpec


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
  num_samples: int = 64  # projector samples per ray
  depth_mode: str = "blend"  # projector depth used in the shape loss ("hard", "blend", "expected")
  projector_impl: str = "xla"  # "pallas" on GPU
  dtype: str = "float32"  # compute dtype of convolutions ("bfloat16" for mixed precision)
  grid: dict = dataclasses.field(default_factory=DEFAULT_GRID.to_dict)
  gripper_camera: dict = dataclasses.field(default_factory=DEFAULT_GRIPPER_CAMERA.to_dict)

  def __post_init__(self):
    res = self.voxel_grid.resolution
    if self.decoder_base * 2 ** len(self.decoder_widths) != res:
      raise ValueError(f"decoder_base {self.decoder_base} x 2^{len(self.decoder_widths)} must equal the "
                       f"grid resolution {res}")
    if self.depth_mode not in ("hard", "blend", "expected"):
      raise ValueError(f"depth_mode must be hard, blend or expected, got {self.depth_mode!r}")
    if self.dtype not in ("float32", "bfloat16"):
      raise ValueError(f"dtype must be float32 or bfloat16, got {self.dtype!r}")

  @property
  def voxel_grid(self) -> VoxelGrid:
    return VoxelGrid.from_dict(self.grid)

  @property
  def gripper_spec(self) -> GripperCameraSpec:
    return GripperCameraSpec.from_dict(self.gripper_camera)

  def to_dict(self) -> dict:
    return dataclasses.asdict(self)

  @classmethod
  def from_dict(cls, d: dict) -> "ModelConfig":
    return configs.from_dict(cls, d, "model config")
