"""Building blocks: residual 2D/3D conv blocks with GroupNorm (no mutable batch statistics)."""

from __future__ import annotations

import jax
from flax import nnx


def _groups(channels: int) -> int:
  for g in (8, 4, 2, 1):
    if channels % g == 0:
      return g
  return 1


class ResBlock(nnx.Module):
  """Pre-activation residual block: GN-ReLU-Conv(stride)-GN-ReLU-Conv, 1x1 projection when needed.

  Works for 2D (``ndim=2``, NHWC) and 3D (``ndim=3``, NDHWC) inputs.
  """

  def __init__(self, cin: int, cout: int, stride: int, ndim: int, *, rngs: nnx.Rngs, dtype=None):
    k = (3,) * ndim
    s = (stride,) * ndim
    self.norm1 = nnx.GroupNorm(cin, num_groups=_groups(cin), rngs=rngs, dtype=dtype)
    self.conv1 = nnx.Conv(cin, cout, k, strides=s, rngs=rngs, dtype=dtype)
    self.norm2 = nnx.GroupNorm(cout, num_groups=_groups(cout), rngs=rngs, dtype=dtype)
    self.conv2 = nnx.Conv(cout, cout, k, rngs=rngs, dtype=dtype)
    self.skip = (nnx.Conv(cin, cout, (1,) * ndim, strides=s, rngs=rngs, dtype=dtype)
                 if (cin != cout or stride != 1) else None)

  def __call__(self, x: jax.Array) -> jax.Array:
    h = self.conv1(nnx.relu(self.norm1(x)))
    h = self.conv2(nnx.relu(self.norm2(h)))
    return h + (self.skip(x) if self.skip is not None else x)


class ImageEncoder(nnx.Module):
  """Residual 2D CNN: (H, W, C) image (+ optional conditioning vector) -> feature vector.

  A stem conv at stride 2, then one stride-2 residual block per entry of ``widths``; the final map
  is flattened, concatenated with the conditioning vector (e.g. the 4x4 view matrix or the 6-DOF
  action) and mapped by two dense layers to ``out_dim``.
  """

  def __init__(self, in_channels: int, image_size: int, widths: tuple[int, ...], cond_dim: int,
               out_dim: int, *, rngs: nnx.Rngs, dtype=None):
    self.stem = nnx.Conv(in_channels, widths[0], (5, 5), strides=(2, 2), rngs=rngs, dtype=dtype)
    blocks, cin = [], widths[0]
    for w in widths:
      blocks.append(ResBlock(cin, w, 2, 2, rngs=rngs, dtype=dtype))
      cin = w
    self.blocks = nnx.List(blocks)
    side = image_size // (2 ** (len(widths) + 1))
    if side < 1:
      raise ValueError(f"image_size {image_size} is too small for {len(widths)} downsamplings (the "
                       f"encoder halves it {len(widths) + 1} times; at least {2 ** (len(widths) + 1)} px): "
                       "give the encoder fewer widths (recipe [model] shape_widths/state_widths/"
                       "local_widths) or render larger images")
    self.norm = nnx.GroupNorm(cin, num_groups=_groups(cin), rngs=rngs, dtype=dtype)
    self.cond = nnx.Linear(cond_dim, 128, rngs=rngs, dtype=dtype) if cond_dim else None
    self.fc1 = nnx.Linear(side * side * cin + (128 if cond_dim else 0), out_dim, rngs=rngs, dtype=dtype)
    self.fc2 = nnx.Linear(out_dim, out_dim, rngs=rngs, dtype=dtype)

  def __call__(self, image: jax.Array, cond: jax.Array | None = None) -> jax.Array:
    """image (B, H, W, C), cond (B, cond_dim) -> (B, out_dim)."""
    h = self.stem(image)
    for blk in self.blocks:
      h = blk(h)
    h = nnx.relu(self.norm(h)).reshape(h.shape[0], -1)
    if self.cond is not None:
      h = jax.numpy.concatenate([h, nnx.relu(self.cond(cond))], axis=-1)
    return self.fc2(nnx.relu(self.fc1(h)))
