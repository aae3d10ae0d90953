"""The learning-free OpenGL depth/silhouette projector of the paper (Sec. III-B, Eq. 1).

For every pixel ray of a camera and every one of D pre-computed sample depths, the world-frame
occupancy grid V is sampled trilinearly (the dense sampling U of Eq. 1). Then

* silhouette  M[h, w] = max_l U[h, w, l];
* depth, three ways (``depth_mode``):
  - ``"hard"`` (the paper): the pre-computed depth of the first sample with U > 0.5, Z_far if
    there is none. Piecewise constant in V, so it has no gradient (the paper's arg-min).
  - ``"blend"`` (default for training): min_l [U_l d_l + (1 - U_l) Z_far], the nearest
    occupancy-blended depth. On rays that reach a fully occupied sample it is that sample's depth
    (within one voxel's march of the hard depth), Z_far on empty rays, in between at soft
    silhouette edges, and its gradient reaches V through one sample per ray (the arg-min), like the
    silhouette's through its arg-max: the backward pass scatters into 8 voxel corners per ray.
  - ``"expected"``: expected ray-termination depth of differentiable ray consistency (Tulsiani et
    al. 2017): sum_l p_l d_l + (prod_l (1 - U_l)) Z_far with p_l = U_l prod_{k<l} (1 - U_k). Its
    gradient touches every sample, so it uses plain autodiff and costs D times more memory in the
    backward pass.

Sample depths are pre-computed once per camera, as the paper does: ``spacing="ndc"`` places them
uniformly in NDC depth exactly as Eq. 1 (z_n = 2 l / D - 1, l = 1..D, mapped through f_e);
``spacing="linear"`` (default) places them uniformly in metric depth between Z_near and Z_far.
NDC spacing crowds samples near Z_near (with Z_near = 0.1, Z_far = 0.8 and D = 64, spacing grows
from 1.4 mm to 7.9 cm), so far surfaces skip whole voxels; linear spacing keeps every sample
within one voxel (1.1 cm) of the next.

Everything is unbatched (one grid, one camera): ``jax.vmap`` over batch x views at the call site.
``impl="xla"`` is plain JAX (any backend, the reference); ``impl="pallas"`` is the fused GPU
kernel of :mod:`dggn_jax.projector_pallas` with the same custom backward.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from dggn_jax import geometry
from dggn_jax.geometry import Camera, VoxelGrid

DEPTH_MODES = ("hard", "blend", "expected")
SPACINGS = ("linear", "ndc")
IMPLS = ("xla", "pallas")


class Projection(NamedTuple):
  depth: jax.Array  # (H, W) metres along the optical axis; Z_far where the ray is empty
  mask: jax.Array  # (H, W) silhouette in [0, 1]


def sample_depths(near, far, num_samples: int, spacing: str = "linear") -> jax.Array:
  """Metric depths (D,) of the D samples along every ray, l = 1..D (the last one at Z_far)."""
  if spacing not in SPACINGS:
    raise ValueError(f"spacing must be one of {SPACINGS}, got {spacing!r}")
  if num_samples < 2:
    raise ValueError(f"num_samples must be >= 2, got {num_samples}")
  frac = jnp.arange(1, num_samples + 1, dtype=jnp.float32) / num_samples
  if spacing == "ndc":
    return geometry.ndc_to_depth(2.0 * frac - 1.0, near, far)
  return near + (far - near) * frac


# --------------------------------------------------------------------------------------------------
# Trilinear sampling of a zero-padded grid
# --------------------------------------------------------------------------------------------------


def _grid_coords(points: jax.Array, grid: VoxelGrid) -> jax.Array:
  """Continuous voxel indices (..., 3) of world points: cell centre ijk sits at ijk exactly."""
  lower = jnp.asarray(grid.lower, jnp.float32)
  size = jnp.asarray(grid.voxel_size, jnp.float32)
  return (points - lower) / size - 0.5


def _corners(u: jax.Array, resolution: int):
  """Flat indices into the padded grid (..., 8) and trilinear weights (..., 8) of coords u (..., 3).

  The grid is padded by one zero cell on every side, so corners at -1 and R read zeros; points
  farther out get weight 0 outright.
  """
  R = resolution
  P = R + 2
  inside = jnp.all((u > -1.0) & (u < R), axis=-1)
  i0f = jnp.clip(jnp.floor(u), -1.0, R - 1.0)
  f = u - i0f
  i0 = i0f.astype(jnp.int32) + 1  # padded index
  idx, wts = [], []
  for dx in (0, 1):
    for dy in (0, 1):
      for dz in (0, 1):
        idx.append(((i0[..., 0] + dx) * P + (i0[..., 1] + dy)) * P + (i0[..., 2] + dz))
        wx = f[..., 0] if dx else 1.0 - f[..., 0]
        wy = f[..., 1] if dy else 1.0 - f[..., 1]
        wz = f[..., 2] if dz else 1.0 - f[..., 2]
        wts.append(wx * wy * wz)
  w = jnp.stack(wts, axis=-1) * inside[..., None]
  return jnp.stack(idx, axis=-1), w


def _pad_flat(occupancy: jax.Array) -> jax.Array:
  return jnp.pad(occupancy, 1).reshape(-1)


def trilinear_flat(occ_flat, resolution, grid, points):
  """Trilinear samples (...,) of a padded, flattened grid (``_pad_flat``) at world points (..., 3)."""
  idx, w = _corners(_grid_coords(points, grid), resolution)
  return jnp.sum(occ_flat[idx] * w, axis=-1)


def trilinear(occupancy: jax.Array, grid: VoxelGrid, points: jax.Array) -> jax.Array:
  """Trilinear samples (...,) of occupancy (R, R, R) at world points (..., 3); zero outside."""
  return trilinear_flat(_pad_flat(occupancy), grid.resolution, grid, points)


# --------------------------------------------------------------------------------------------------
# Ray marching (plain JAX)
# --------------------------------------------------------------------------------------------------


class _March(NamedTuple):
  mask: jax.Array  # (N,) max_l U
  mask_arg: jax.Array  # (N,) int32 arg-max l
  hard: jax.Array  # (N,) depth of first U > 0.5, far if none
  blend: jax.Array  # (N,) min_l U d + (1 - U) far
  blend_arg: jax.Array  # (N,) int32 arg-min l


def fold_sample(carry, l, d, u, far):
  """Fold sample ``l`` (depth ``d``, occupancy ``u``, per ray) into the running ray reductions.

  carry = (mask, mask_arg, hard, blend, blend_arg) as in ``_March``. Strict comparisons keep the
  first arg-max / arg-min; U = 0 changes nothing (mask starts at 0, blend at Z_far). Shared by the
  XLA scan and the Pallas kernel, so both reduce identically.
  """
  mask, mask_arg, hard, blend, blend_arg = carry
  better = u > mask
  mask = jnp.where(better, u, mask)
  mask_arg = jnp.where(better, l, mask_arg)
  first = (u > 0.5) & (hard >= far)
  hard = jnp.where(first, d, hard)
  b = far + u * (d - far)  # = u d + (1 - u) Z_far; d - Z_far is one scalar per sample
  closer = b < blend
  blend = jnp.where(closer, b, blend)
  blend_arg = jnp.where(closer, l, blend_arg)
  return mask, mask_arg, hard, blend, blend_arg


def _march_xla(occ_flat, resolution, grid, origin, dirs, depths, far) -> _March:
  """March N rays (dirs (N, 3) at unit depth from origin (3,)) through D sample depths (D,)."""
  n = dirs.shape[0]

  def step(carry, inp):
    l, d = inp
    u = trilinear_flat(occ_flat, resolution, grid, origin + d * dirs)
    return fold_sample(carry, l, d, u, far), None

  zeros = jnp.zeros((n,), jnp.float32)
  izeros = jnp.zeros((n,), jnp.int32)
  init = (zeros, izeros, zeros + far, zeros + far, izeros)
  ls = jnp.arange(depths.shape[0], dtype=jnp.int32)
  out, _ = jax.lax.scan(step, init, (ls, depths))
  return _March(*out)


def _expected_depth_xla(occ_flat, resolution, grid, origin, dirs, depths, far):
  """Expected termination depth (N,) with plain autodiff through a scan over samples."""

  def step(carry, d):
    trans, acc = carry
    u = trilinear_flat(occ_flat, resolution, grid, origin + d * dirs)
    acc = acc + trans * u * d
    trans = trans * (1.0 - u)
    return (trans, acc), None

  n = dirs.shape[0]
  (trans, acc), _ = jax.lax.scan(step, (jnp.ones((n,), jnp.float32), jnp.zeros((n,), jnp.float32)),
                                 depths)
  return acc + trans * far


# --------------------------------------------------------------------------------------------------
# The cheap custom backward: one sample per ray for the mask (arg-max) and blended depth (arg-min)
# --------------------------------------------------------------------------------------------------


def _scatter_one_sample(resolution, grid, origin, dirs, depths, arg, g):
  """Cotangent (R, R, R) of occupancy from per-ray cotangents g (N,) on the samples at ``arg`` (N,)."""
  R = resolution
  points = origin + depths[arg][:, None] * dirs
  idx, w = _corners(_grid_coords(points, grid), R)
  flat = jnp.zeros(((R + 2) ** 3,), jnp.float32).at[idx.reshape(-1)].add((w * g[:, None]).reshape(-1))
  return flat.reshape((R + 2,) * 3)[1:-1, 1:-1, 1:-1]


class _Static(NamedTuple):
  """Everything static about one projection (hashable: a non-differentiable custom_vjp argument)."""
  grid: VoxelGrid
  impl: str
  num_samples: int
  spacing: str
  height: int
  width: int


def _rays(cfg: _Static, view, projection):
  """Origin (3,), unit-depth directions (H*W, 3), sample depths (D,) and Z_far of a camera."""
  cam = Camera(view=view, projection=projection, height=cfg.height, width=cfg.width)
  origin, dirs = geometry.pixel_rays(cam)
  near, far = geometry.clip_planes(projection)
  return origin, dirs.reshape(-1, 3), sample_depths(near, far, cfg.num_samples, cfg.spacing), far


def _forward(cfg: _Static, occupancy, view, projection) -> _March:
  origin, dirs, depths, far = _rays(cfg, view, projection)
  if cfg.impl == "pallas":
    from dggn_jax import projector_pallas  # GPU kernel, imported on demand
    # Pixel tiles (image_width) measured no slower than row tiles (benchmarks/results/projector_h100.json).
    return projector_pallas.march(occupancy, cfg.grid, origin, dirs, depths, far,
                                  image_width=cfg.width)
  return _march_xla(_pad_flat(occupancy), cfg.grid.resolution, cfg.grid, origin, dirs, depths, far)


@functools.partial(jax.custom_vjp, nondiff_argnums=(0,))
def _mask_and_depths(cfg: _Static, occupancy, view, projection):
  out = _forward(cfg, occupancy, view, projection)
  return out.mask, out.hard, out.blend


def _mask_and_depths_fwd(cfg, occupancy, view, projection):
  out = _forward(cfg, occupancy, view, projection)
  return (out.mask, out.hard, out.blend), (view, projection, out.mask_arg, out.blend_arg)


def _mask_and_depths_bwd(cfg, res, cts):
  view, projection, mask_arg, blend_arg = res
  g_mask, _g_hard, g_blend = cts  # the hard depth is piecewise constant: no gradient
  origin, dirs, depths, far = _rays(cfg, view, projection)
  # d blend / d U at the arg-min sample is (d_l - Z_far).
  g_blend = g_blend * (depths[blend_arg] - far)
  # One scatter for both: the rays twice, at their arg-max and at their arg-min samples.
  scatter = _scatter_one_sample
  if cfg.impl == "pallas":  # atomic adds beat XLA's scatter here (benchmarks/results/projector_h100.json)
    from dggn_jax import projector_pallas
    scatter = projector_pallas.scatter_one_sample
  g_occ = scatter(cfg.grid.resolution, cfg.grid, origin, jnp.concatenate([dirs, dirs]), depths,
                  jnp.concatenate([mask_arg, blend_arg]), jnp.concatenate([g_mask, g_blend]))
  return g_occ, jnp.zeros_like(view), jnp.zeros_like(projection)


_mask_and_depths.defvjp(_mask_and_depths_fwd, _mask_and_depths_bwd)


# --------------------------------------------------------------------------------------------------
# Public API
# --------------------------------------------------------------------------------------------------


def _validate(occupancy, camera: Camera, grid: VoxelGrid, num_samples, spacing, depth_mode, impl):
  if not isinstance(grid, VoxelGrid):
    raise ValueError(f"grid must be a VoxelGrid, got {type(grid).__name__}")
  if not isinstance(camera, Camera):
    raise ValueError(f"camera must be a geometry.Camera, got {type(camera).__name__}")
  shape = tuple(np.shape(occupancy))
  if shape != grid.shape:
    hint = ""
    if len(shape) > 3 and shape[-3:] == grid.shape:
      hint = " It looks batched: project() is unbatched, wrap it in jax.vmap."
    raise ValueError(f"occupancy must have shape {grid.shape} (the grid's), got {shape}.{hint}")
  camera.validate()
  if depth_mode not in DEPTH_MODES:
    raise ValueError(f"depth_mode must be one of {DEPTH_MODES}, got {depth_mode!r}")
  if impl not in IMPLS:
    raise ValueError(f"impl must be one of {IMPLS}, got {impl!r}")
  if impl == "pallas" and depth_mode == "expected":
    raise ValueError("depth_mode='expected' needs full autodiff and is only in impl='xla'")
  if spacing not in SPACINGS:
    raise ValueError(f"spacing must be one of {SPACINGS}, got {spacing!r}")
  if int(num_samples) < 2:
    raise ValueError(f"num_samples must be >= 2, got {num_samples}")


def project(occupancy: jax.Array, camera: Camera, grid: VoxelGrid, *, num_samples: int = 64,
            spacing: str = "linear", depth_mode: str = "blend", impl: str = "xla") -> Projection:
  """Depth and silhouette of an occupancy grid seen by one camera (paper Eq. 1).

  occupancy: (R, R, R) in [0, 1], the world-frame grid described by ``grid``.
  camera: Camera with view (4, 4) and projection (4, 4) OpenGL matrices, height H, width W.
  Returns Projection(depth (H, W) metres, Z_far where empty; mask (H, W) in [0, 1]).
  Gradients flow to ``occupancy`` (not to the camera) through the mask and, unless
  ``depth_mode="hard"``, the depth.
  """
  _validate(occupancy, camera, grid, num_samples, spacing, depth_mode, impl)
  occupancy = jnp.asarray(occupancy, jnp.float32)
  view = jnp.asarray(camera.view, jnp.float32)
  projection = jnp.asarray(camera.projection, jnp.float32)
  H, W = int(camera.height), int(camera.width)
  cfg = _Static(grid, impl, int(num_samples), spacing, H, W)
  mask, hard, blend = _mask_and_depths(cfg, occupancy, view, projection)
  if depth_mode == "expected":
    origin, dirs, depths, far = _rays(cfg, view, projection)
    depth = _expected_depth_xla(_pad_flat(occupancy), grid.resolution, grid, origin, dirs, depths, far)
    return Projection(depth=depth.reshape(H, W), mask=mask.reshape(H, W))
  depth = hard if depth_mode == "hard" else blend
  return Projection(depth=depth.reshape(H, W), mask=mask.reshape(H, W))


def project_global(occupancy, camera, grid, **kw) -> Projection:
  """The global view at the input resolution (the rig camera, 128 x 128 by default)."""
  return project(occupancy, camera, grid, **kw)


def project_local(occupancy, T_world_grasp, grid, spec=None, **kw) -> Projection:
  """The local gripper view (48 x 48 by default) with the gripper at T_world_grasp (4, 4) as camera."""
  from dggn_jax.rig import DEFAULT_GRIPPER_CAMERA
  spec = DEFAULT_GRIPPER_CAMERA if spec is None else spec
  geometry._check_shape("T_world_grasp", T_world_grasp, (4, 4))
  return project(occupancy, spec.camera(T_world_grasp), grid, **kw)
