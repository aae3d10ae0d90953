"""Fused Pallas (Triton) kernels for the depth/silhouette projector of :mod:`dggn_jax.projector`.

``march`` is ``projector._march_xla`` as one kernel: each program takes a block of pixel rays of one
camera, walks the D sample depths in a ``fori_loop`` and, at every sample, gathers the 8 trilinear
corners from a table in global memory (by default, ``corners="packed"``, ``_pack_cells``' table of
each cell's 8 corners of the zero-padded grid; or the padded grid itself, 34^3 floats = 157 KB) and
folds the sample into five running per-ray reductions
held in registers (max U and its arg-max, first depth with U > 0.5, min blended depth and its
arg-min). The (N, D) sample volume never exists.

Two things make it cheaper than a plain fused loop, and neither changes a single output bit:

* **Box skipping.** Every ray's depth interval inside the padded grid box is computed once per ray
  (slab test, on a box widened by ``_BOX_MARGIN`` voxels so that float rounding can never put a
  sample that the trilinear ``inside`` test accepts outside it). A sample whose depth lies outside
  the union of the block's intervals is skipped with a block-uniform ``lax.cond``: there U = 0
  exactly, and U = 0 changes none of the reductions (strict ``>``/``<`` against a mask that starts
  at 0 and a blend that starts at Z_far). Inside the block's range, the corner loads of lanes whose
  own sample is outside the grid are masked off, so they cost no memory traffic.
* **Pixel tiles.** With ``image_width`` given (and the image divisible into tiles), a program takes a
  ``TH x TW`` tile of pixels instead of consecutive pixels of a row, so a warp's lanes fetch nearby
  voxels and share cache lines.

Everything else is bit-for-bit the arithmetic of ``projector._corners`` / ``_march_xla`` in the same
order (division by the voxel size as multiplication by its float32 reciprocal, as XLA rewrites it;
the 8 corner terms summed in corner order), the same ties (first arg-max / arg-min: strict
comparisons) and the same zero-outside rule. In interpret mode on CPU both paths are compiled by
XLA and agree exactly; on a GPU they agree to float rounding (FMA contraction and XLA's reduction
order differ).

``scatter_one_sample`` is a drop-in for ``projector._scatter_one_sample`` (the custom backward): per
ray, the 8 corner contributions of one sample are added with atomic adds straight into a padded
(R + 2)^3 buffer; lanes whose sample is outside the grid (weight 0) issue none.

Both are unbatched (one grid, one camera) and work under ``jax.vmap`` (the Pallas batching rule adds
grid axes; an unbatched occupancy in an inner vmap is shared) and ``jax.jit``. On a CPU backend they
run in Pallas interpret mode (slow, for tests).
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax
from jax.experimental import pallas as pl
from jax.experimental.pallas import triton as plgpu

from dggn_jax import projector
from dggn_jax.geometry import VoxelGrid

# Widening (in voxels) of the box used to skip samples; far above float32 rounding of the
# continuous voxel coordinates (~1e-5 voxels for cameras within metres of the grid).
_BOX_MARGIN = 0.05
# Directions with a smaller component along an axis are treated as parallel to it.
_PARALLEL_EPS = 1e-20
# Stands for +infinity in depth intervals (the Triton lowering takes no infinite constants).
_FAR_AWAY = 3.0e38

DEFAULT_BLOCK_RAYS = 256
DEFAULT_NUM_WARPS = 4
DEFAULT_TILE_WIDTH = 8
CORNERS = ("grid", "packed", "packed_vec")
# "packed" beats "grid" for the global forward at B=256 x 4 views (bench_projector.py sweep,
# benchmarks/results/projector_h100.json); same bits.
DEFAULT_CORNERS = "packed"
ARITHS = ("exact", "fast")
# "fast" (u = a + d b per sample, no index clipping): 2.74-3.02 ms against "exact" 3.16-3.45 ms in
# that sweep, depth within 2.1e-6 of the XLA projector (exact: 1.2e-7).
DEFAULT_ARITH = "fast"
_MIN_TILE_RAYS = 32


class _Geo(NamedTuple):
  """Static float32 constants of a VoxelGrid, exactly as XLA folds them in ``_grid_coords``."""
  resolution: int
  lower: tuple[float, float, float]  # float32 values
  inv_size: tuple[float, float, float]  # float32(1) / float32(voxel_size), XLA's rewrite of "/ size"
  box_lo: tuple[float, float, float]  # world bounds of the padded box, widened by _BOX_MARGIN
  box_hi: tuple[float, float, float]


def _geo(grid: VoxelGrid) -> _Geo:
  size = np.asarray(grid.voxel_size, np.float64)
  lower = np.asarray(grid.lower, np.float64)
  upper = np.asarray(grid.upper, np.float64)
  lower32 = np.asarray(lower, np.float32)
  inv32 = np.float32(1.0) / np.asarray(size, np.float32)
  pad = (0.5 + _BOX_MARGIN) * size
  return _Geo(int(grid.resolution), tuple(float(x) for x in lower32), tuple(float(x) for x in inv32),
              tuple(float(x) for x in lower - pad), tuple(float(x) for x in upper + pad))


class _Layout(NamedTuple):
  """How rays map onto programs: ``rows`` x ``cols`` pixel tiles, or 1-D blocks (rows == 0)."""
  block: int  # rays per program
  rows: int  # tile height (0: 1-D blocks of consecutive rays)
  cols: int  # tile width
  width: int  # image width (tiles only)
  num_programs: int
  padded: int  # number of rays the kernel sees (>= N; 1-D blocks pad the tail)


def _pow2_divisor(n: int, cap: int) -> int:
  """Largest power of two <= cap dividing n."""
  p = 1
  while p * 2 <= cap and n % (p * 2) == 0:
    p *= 2
  return p


def _layout(n: int, block_rays: int, image_width: int | None) -> _Layout:
  if block_rays < 1 or block_rays & (block_rays - 1):
    raise ValueError(f"block_rays must be a positive power of two, got {block_rays}")
  if image_width is not None:
    W = int(image_width)
    if W <= 0 or n % W:
      raise ValueError(f"image_width={image_width} does not divide the number of rays {n}")
    H = n // W
    tw = _pow2_divisor(W, min(DEFAULT_TILE_WIDTH, block_rays))
    th = _pow2_divisor(H, block_rays // tw)
    if th * tw >= min(_MIN_TILE_RAYS, block_rays):
      return _Layout(th * tw, th, tw, W, (H // th) * (W // tw), n)
  num = -(-n // block_rays)
  return _Layout(block_rays, 0, 0, 0, num, num * block_rays)


def _ray_ids(layout: _Layout) -> jax.Array:
  """Ray indices (int32) of this program: (rows, cols) for tiles, (block,) for 1-D blocks."""
  pid = pl.program_id(0)
  if layout.rows:
    tiles_per_row = layout.width // layout.cols
    ty = pid // tiles_per_row
    tx = pid - ty * tiles_per_row
    r = ty * layout.rows + lax.broadcasted_iota(jnp.int32, (layout.rows, layout.cols), 0)
    c = tx * layout.cols + lax.broadcasted_iota(jnp.int32, (layout.rows, layout.cols), 1)
    return r * layout.width + c
  return pid * layout.block + lax.broadcasted_iota(jnp.int32, (layout.block,), 0)


def _reduce_all(x, op):
  while x.ndim:  # the Triton lowering reduces one axis at a time
    x = op(x, axis=x.ndim - 1)
  return x


def _coords(o, v, d, geo: _Geo):
  """Continuous voxel coordinates of origin + d * dir, in ``_grid_coords``' exact arithmetic."""
  return [((o[c] + d * v[c]) - geo.lower[c]) * geo.inv_size[c] - 0.5 for c in range(3)]


def _inside(u, R: int):
  """Whether coords u lie where trilinear sampling of the zero-padded grid can be non-zero: the
  one zero-outside rule of both arithmetics (and of ``projector._corners``)."""
  return (u[0] > -1.0) & (u[0] < R) & (u[1] > -1.0) & (u[1] < R) & (u[2] > -1.0) & (u[2] < R)


def _corners(u, geo: _Geo, corners: str = "grid"):
  """Base flat index, inside flag and per-axis (w0, w1) weights of coords u.

  The index is into the padded grid for ``corners="grid"``, and the cell index (times 8: the
  first of the cell's 8 corner values) into ``_pack_cells``' table otherwise.
  """
  R = geo.resolution
  P = R + 2
  inside = _inside(u, R)
  i0 = []
  w = []
  for c in range(3):
    i0f = jnp.clip(jnp.floor(u[c]), -1.0, R - 1.0)
    f = u[c] - i0f
    i0.append(i0f.astype(jnp.int32) + 1)
    w.append((1.0 - f, f))
  if corners == "grid":
    return (i0[0] * P + i0[1]) * P + i0[2], inside, w
  C = P - 1  # cells per axis: i0 + 1 lies in [0, R]
  return ((i0[0] * C + i0[1]) * C + i0[2]) * 8, inside, w


def _corner_terms(geo: _Geo):
  """(flat offset, dx, dy, dz) of the 8 corners, in ``projector._corners``' order."""
  P = geo.resolution + 2
  return [((dx * P + dy) * P + dz, dx, dy, dz) for dx in (0, 1) for dy in (0, 1) for dz in (0, 1)]


def _pack_cells(occupancy):
  """Per-cell table ((R + 1)^3 * 8,): each cell's 8 trilinear corners of the zero-padded grid,
  contiguous and in ``_corner_terms``' order, so a sample reads one 32-byte run instead of 4
  cache lines. Costs 8x the grid's memory (1.2 MB per 32^3 volume)."""
  padded = jnp.pad(occupancy, 1)
  C = padded.shape[0] - 1
  cells = [padded[dx:dx + C, dy:dy + C, dz:dz + C] for dx in (0, 1) for dy in (0, 1) for dz in (0, 1)]
  return jnp.stack(cells, axis=-1).reshape(-1)


def _sample_occupancy(table_ref, base, inside, w, geo: _Geo, corners: str):
  """Trilinear U of one sample per ray: the 8 corner terms summed in corner order.

  "grid" and "packed" add the terms one by one (bit-identical to ``projector._corners``);
  "packed_vec" loads the cell's 8 values as one (..., 8) block and sums them with a reduction
  (same terms, another summation order: equal to float rounding).
  """
  if corners == "packed_vec":
    k = lax.broadcasted_iota(jnp.int32, base.shape + (8,), base.ndim)
    occ = plgpu.load(table_ref.at[base[..., None] + k], mask=inside[..., None], other=0.0)

    def axis_weight(c, bit):
      return jnp.where(bit == 1, w[c][1][..., None], w[c][0][..., None])

    wk = (axis_weight(0, (k >> 2) & 1) * axis_weight(1, (k >> 1) & 1)) * axis_weight(2, k & 1)
    return jnp.sum(occ * wk, axis=-1)
  u = None
  for j, (off, dx, dy, dz) in enumerate(_corner_terms(geo)):
    occ = plgpu.load(table_ref.at[base + (off if corners == "grid" else j)], mask=inside, other=0.0)
    t = occ * ((w[0][dx] * w[1][dy]) * w[2][dz])
    u = t if u is None else u + t
  return u


def _sample_fast(table_ref, u, geo: _Geo, corners: str, interpret: bool):
  """Trilinear U of one sample per ray, ``arith="fast"``: seven lerps instead of eight weights.

  Same corners, same zero-outside rule and inside test as ``_corners`` (so U = 0 exactly where the
  exact path has 0), but no clipping of the cell index (lanes outside the grid load nothing) and
  ``a + t (b - a)`` nested along z, y, x: about a third fewer instructions per sample, equal to
  the exact path to float rounding.
  """
  R = geo.resolution
  inside = _inside(u, R)
  fl = [jnp.floor(x) for x in u]
  f = [u[c] - fl[c] for c in range(3)]
  i = [x.astype(jnp.int32) for x in fl]
  if corners == "grid":
    P = R + 2
    base = (i[0] * P + i[1]) * P + i[2] + (P * P + P + 1)  # + 1 on every axis: the padding
    offsets = [off for off, *_ in _corner_terms(geo)]
    size = P ** 3
  else:
    C = R + 1
    base = ((i[0] * C + i[1]) * C + i[2] + (C * C + C + 1)) * 8
    offsets = list(range(8))
    size = C ** 3 * 8
  if interpret:  # the interpreter gathers masked-off lanes too: keep their index in the table
    base = jnp.clip(base, 0, size - 1 - offsets[-1])
  val = [plgpu.load(table_ref.at[base + off], mask=inside, other=0.0) for off in offsets]

  def lerp(a, b, t):
    return a + t * (b - a)

  # Corner j = 4 dx + 2 dy + dz (``_corner_terms``' order).
  c0 = lerp(lerp(val[0], val[1], f[2]), lerp(val[2], val[3], f[2]), f[1])
  c1 = lerp(lerp(val[4], val[5], f[2]), lerp(val[6], val[7], f[2]), f[1])
  return lerp(c0, c1, f[0])


def _box_interval(o, v, geo: _Geo):
  """Per-ray depth interval [enter, exit] inside the widened padded box (enter > exit: misses)."""
  big = jnp.full(v[0].shape, _FAR_AWAY, jnp.float32)
  enter, exit_ = -big, big
  for c in range(3):
    parallel = jnp.abs(v[c]) <= _PARALLEL_EPS
    safe_v = jnp.where(parallel, 1.0, v[c])
    t1 = (geo.box_lo[c] - o[c]) / safe_v
    t2 = (geo.box_hi[c] - o[c]) / safe_v
    # A ray parallel to this slab is inside it everywhere or nowhere.
    in_slab = (o[c] > geo.box_lo[c]) & (o[c] < geo.box_hi[c])
    t_in = jnp.where(parallel, jnp.where(in_slab, -big, big), jnp.minimum(t1, t2))
    t_out = jnp.where(parallel, jnp.where(in_slab, big, -big), jnp.maximum(t1, t2))
    enter = jnp.maximum(enter, t_in)
    exit_ = jnp.minimum(exit_, t_out)
  hit = enter <= exit_
  return jnp.where(hit, enter, big), jnp.where(hit, exit_, -big)


def _march_kernel(origin_ref, dirs_ref, depths_ref, far_ref, occ_ref, mask_ref, marg_ref, hard_ref,
                  blend_ref, barg_ref, *, layout: _Layout, geo: _Geo, num_samples: int,
                  corners: str, arith: str, interpret: bool):
  n = _ray_ids(layout)
  o = [origin_ref[c] for c in range(3)]
  v = [dirs_ref[n * 3 + c] for c in range(3)]
  far = far_ref[0]
  enter, exit_ = _box_interval(o, v, geo)
  lo = _reduce_all(enter, jnp.min)
  hi = _reduce_all(exit_, jnp.max)
  if arith == "fast":  # voxel coordinates as u = a + d b: one FMA per axis and sample
    a = [(o[c] - geo.lower[c]) * geo.inv_size[c] - 0.5 for c in range(3)]
    b = [v[c] * geo.inv_size[c] for c in range(3)]

  def sample(l, carry):
    d = depths_ref[l]

    def visit(carry):
      if arith == "fast":
        u = _sample_fast(occ_ref, [a[c] + d * b[c] for c in range(3)], geo, corners, interpret)
      else:
        base, inside, w = _corners(_coords(o, v, d, geo), geo, corners)
        u = _sample_occupancy(occ_ref, base, inside, w, geo, corners)
      return projector.fold_sample(carry, l, d, u, far)

    return lax.cond((d >= lo) & (d <= hi), visit, lambda c: c, carry)

  zeros = jnp.zeros(n.shape, jnp.float32)
  izeros = jnp.zeros(n.shape, jnp.int32)
  init = (zeros, izeros, zeros + far, zeros + far, izeros)
  mask, marg, hard, blend, barg = lax.fori_loop(0, num_samples, sample, init)
  mask_ref[n] = mask
  marg_ref[n] = marg
  hard_ref[n] = hard
  blend_ref[n] = blend
  barg_ref[n] = barg


def _use_interpret(interpret):
  return jax.default_backend() == "cpu" if interpret is None else bool(interpret)


def _check(name, x, ndim, last=None):
  shape = tuple(np.shape(x))
  if len(shape) != ndim or (last is not None and shape[-1] != last):
    want = f"{ndim}-D" + (f" with last axis {last}" if last is not None else "")
    hint = " It looks batched: these functions are unbatched, wrap them in jax.vmap." if (
        len(shape) > ndim) else ""
    raise ValueError(f"{name} must be {want}, got shape {shape}.{hint}")


def _prepare(grid, origin, dirs, depths, layout):
  _check("origin", origin, 1, 3)
  _check("dirs", dirs, 2, 3)
  _check("depths", depths, 1)
  dirs = jnp.asarray(dirs, jnp.float32)
  n = dirs.shape[0]
  if layout.padded > n:
    dirs = jnp.pad(dirs, ((0, layout.padded - n), (0, 0)))
  return (jnp.asarray(origin, jnp.float32), dirs.reshape(-1), jnp.asarray(depths, jnp.float32))


def march(occupancy, grid: VoxelGrid, origin, dirs, depths, far, *, image_width: int | None = None,
          block_rays: int = DEFAULT_BLOCK_RAYS, num_warps: int = DEFAULT_NUM_WARPS,
          corners: str = DEFAULT_CORNERS, arith: str | None = None,
          interpret: bool | None = None) -> projector._March:
  """Fused ray march with exactly ``projector._march_xla``'s semantics.

  occupancy: (R, R, R) world-frame grid described by ``grid``. origin: (3,) camera centre.
  dirs: (N, 3) ray directions at unit depth. depths: (D,) sample depths. far: () Z_far.
  image_width: if given (N = H * W), programs take pixel tiles instead of runs of a row (faster on
  GPU, same outputs). block_rays: rays per program (power of two). corners: where the 8 trilinear
  corners are read from (``CORNERS``): "grid" the padded grid, "packed" a per-cell table of 8
  contiguous values (same bits), "packed_vec" that table read as one block (equal to rounding).
  arith: "exact" the reference's arithmetic to the bit (on CPU), "fast" fewer instructions per
  sample (``_sample_fast``; "grid" and "packed" corners only), equal to rounding; None:
  ``DEFAULT_ARITH`` (read at call time).
  interpret: run the Pallas interpreter (default: only on a CPU backend).
  Returns projector._March of (N,) arrays.
  """
  if not isinstance(grid, VoxelGrid):
    raise ValueError(f"grid must be a VoxelGrid, got {type(grid).__name__}")
  if tuple(np.shape(occupancy)) != grid.shape:
    raise ValueError(f"occupancy must have shape {grid.shape} (the grid's), got {np.shape(occupancy)}")
  if np.shape(far) not in ((), (1,)):
    raise ValueError(f"far must be a scalar, got shape {np.shape(far)}")
  n = int(np.shape(dirs)[0]) if np.ndim(dirs) == 2 else -1
  layout = _layout(n, int(block_rays), image_width) if n > 0 else None
  if layout is None:
    _check("dirs", dirs, 2, 3)
    raise ValueError("dirs must hold at least one ray")
  if corners not in CORNERS:
    raise ValueError(f"corners must be one of {CORNERS}, got {corners!r}")
  arith = DEFAULT_ARITH if arith is None else arith
  if arith not in ARITHS:
    raise ValueError(f"arith must be one of {ARITHS}, got {arith!r}")
  if arith == "fast" and corners == "packed_vec":
    raise ValueError('arith="fast" reads corners one by one: use corners="packed" or "grid"')
  interp = _use_interpret(interpret)
  origin, dirs_flat, depths = _prepare(grid, origin, dirs, depths, layout)
  geo = _geo(grid)
  occupancy = jnp.asarray(occupancy, jnp.float32)
  table = projector._pad_flat(occupancy) if corners == "grid" else _pack_cells(occupancy)
  far = jnp.reshape(jnp.asarray(far, jnp.float32), (1,))
  f32 = jax.ShapeDtypeStruct((layout.padded,), jnp.float32)
  i32 = jax.ShapeDtypeStruct((layout.padded,), jnp.int32)
  kernel = functools.partial(_march_kernel, layout=layout, geo=geo,
                             num_samples=int(depths.shape[0]), corners=corners, arith=arith,
                             interpret=interp)
  out = pl.pallas_call(
      kernel,
      out_shape=(f32, i32, f32, f32, i32),
      grid=(layout.num_programs,),
      interpret=interp,
      compiler_params=plgpu.CompilerParams(num_warps=int(num_warps), num_stages=1),
      name="dggn_march",
  )(origin, dirs_flat, depths, far, table)
  return projector._March(*(x[:n] for x in out))


def _scatter_kernel(origin_ref, dirs_ref, depths_ref, arg_ref, g_ref, zeros_ref, out_ref, *,
                    layout: _Layout, geo: _Geo, num_rays: int, interpret: bool):
  del zeros_ref  # aliased to out_ref: it only supplies the zero initial value
  n = _ray_ids(layout)
  valid = n < num_rays
  o = [origin_ref[c] for c in range(3)]
  v = [dirs_ref[n * 3 + c] for c in range(3)]
  g = g_ref[n]
  d = depths_ref[arg_ref[n]]
  base, inside, w = _corners(_coords(o, v, d, geo), geo)
  live = inside & valid
  for off, dx, dy, dz in _corner_terms(geo):
    contrib = ((w[0][dx] * w[1][dy]) * w[2][dz]) * g
    idx = base + off
    if interpret:
      # The interpreter's atomic_add is a gather-then-set (duplicates collide) without masks;
      # programs run one after another there, so a read-modify-write of the whole buffer is exact.
      out_ref[...] = out_ref[...] + jnp.zeros(out_ref.shape, jnp.float32).at[idx].add(
          jnp.where(live, contrib, 0.0))
    else:
      plgpu.atomic_add(out_ref, idx, contrib, mask=live)


def scatter_one_sample(resolution, grid: VoxelGrid, origin, dirs, depths, arg, g, *,
                       block_rays: int = DEFAULT_BLOCK_RAYS, num_warps: int = DEFAULT_NUM_WARPS,
                       interpret: bool | None = None):
  """Drop-in for ``projector._scatter_one_sample``: cotangent (R, R, R) of the occupancy.

  Per-ray cotangents g (M,) on the samples at ``arg`` (M,) (int32 sample indices into depths (D,))
  of rays dirs (M, 3) from origin (3,) go to the 8 trilinear corners of each sample through atomic
  adds into a zero-padded (R + 2)^3 buffer, whose interior is returned. Float sums are in atomic
  order, so they equal the XLA scatter-add to rounding, not bit for bit.
  """
  if not isinstance(grid, VoxelGrid):
    raise ValueError(f"grid must be a VoxelGrid, got {type(grid).__name__}")
  if int(resolution) != grid.resolution:
    raise ValueError(f"resolution {resolution} differs from the grid's {grid.resolution}")
  _check("dirs", dirs, 2, 3)
  m = int(np.shape(dirs)[0])
  if m < 1:
    raise ValueError("dirs must hold at least one ray")
  _check("arg", arg, 1)
  _check("g", g, 1)
  if np.shape(arg)[0] != m or np.shape(g)[0] != m:
    raise ValueError(f"arg {np.shape(arg)} and g {np.shape(g)} must have one entry per ray ({m})")
  layout = _layout(m, int(block_rays), None)
  origin, dirs_flat, depths = _prepare(grid, origin, dirs, depths, layout)
  pad = layout.padded - m
  arg = jnp.pad(jnp.asarray(arg, jnp.int32), (0, pad))
  g = jnp.pad(jnp.asarray(g, jnp.float32), (0, pad))
  geo = _geo(grid)
  P = grid.resolution + 2
  interp = _use_interpret(interpret)
  kernel = functools.partial(_scatter_kernel, layout=layout, geo=geo, num_rays=m, interpret=interp)
  zeros = jnp.zeros((P ** 3,), jnp.float32)
  flat = pl.pallas_call(
      kernel,
      out_shape=jax.ShapeDtypeStruct((P ** 3,), jnp.float32),
      grid=(layout.num_programs,),
      input_output_aliases={5: 0},
      interpret=interp,
      compiler_params=plgpu.CompilerParams(num_warps=int(num_warps), num_stages=1),
      name="dggn_scatter",
  )(origin, dirs_flat, depths, arg, g, zeros)
  return flat.reshape((P,) * 3)[1:-1, 1:-1, 1:-1]
