"""The fused Pallas projector kernels (interpret mode on CPU) against the plain-JAX reference."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from dggn_jax import geometry, projector
from dggn_jax import projector_pallas as pp
from dggn_jax.geometry import VoxelGrid

GRID = VoxelGrid(lower=(-0.1, -0.1, 0.0), upper=(0.1, 0.1, 0.2), resolution=16)
CENTER = np.array([0.0, 0.0, 0.1])
D = 16
# Interpret mode compiles the kernel body with XLA like the reference, so values agree to the bit
# on this backend; the tolerance only guards against a different XLA fusing differently.
TOL = 1e-6


def _camera(eye, target, height=12, width=10, near=0.05, far=0.6, fovy=0.9):
  T = geometry.look_at(jnp.asarray(eye, jnp.float32), jnp.asarray(target, jnp.float32))
  return geometry.make_camera(T, fovy, height, width, near, far)


def _cameras(seed, count, height=12, width=10):
  """Random cameras around the grid: outside it, one inside it, one looking straight down."""
  rng = np.random.default_rng(seed)
  cams = []
  for i in range(count):
    if i == 0:
      eye, target = CENTER + [0.02, -0.01, 0.03], CENTER + [0.1, 0.05, -0.05]  # inside the grid
    elif i == 1:
      eye, target = CENTER + [0.0, 0.0, 0.3], CENTER  # axis-aligned central ray
    else:
      d = rng.normal(size=3)
      eye = CENTER + rng.uniform(0.15, 0.4) * d / np.linalg.norm(d)
      target = CENTER + rng.normal(0.0, 0.05, size=3)
    cams.append(_camera(eye, target, height, width))
  return cams


def _occupancy(seed, binary=False):
  rng = np.random.default_rng(seed)
  occ = rng.uniform(size=GRID.shape)
  if binary:
    occ = (occ > 0.7).astype(np.float32)
  return jnp.asarray(occ, jnp.float32)


def _rays(cam):
  cfg = projector._Static(GRID, "xla", D, "linear", cam.height, cam.width)
  return projector._rays(cfg, cam.view, cam.projection)


def _reference(occ, cam):
  origin, dirs, depths, far = _rays(cam)
  return projector._march_xla(projector._pad_flat(occ), GRID.resolution, GRID, origin, dirs, depths,
                              far)


def _stacked_rays(cams):
  rays = [_rays(c) for c in cams]
  return tuple(jnp.stack([r[k] for r in rays]) for k in range(4))


@jax.jit
def _reference_views(occ, origin, dirs, depths, far):
  """_march_xla of one grid seen by a stack of cameras (vmapped, one compile)."""
  flat = projector._pad_flat(occ)
  return jax.vmap(lambda o, d, z, f: projector._march_xla(flat, GRID.resolution, GRID, o, d, z, f))(
      origin, dirs, depths, far)


def _assert_march_equal(got, want):
  for name in projector._March._fields:
    a, b = np.asarray(getattr(got, name)), np.asarray(getattr(want, name))
    assert a.shape == b.shape and a.dtype == b.dtype, name
    if a.dtype == np.int32:
      np.testing.assert_array_equal(a, b, err_msg=name)
    else:
      np.testing.assert_allclose(a, b, rtol=TOL, atol=TOL, err_msg=name)


@pytest.mark.parametrize("binary,layout", [
    (False, dict(block_rays=32)),  # several programs, the last one padded; default corners (packed)
    (True, dict(block_rays=128)),  # one program; a binary grid has many near-ties
    (False, dict(block_rays=32, image_width=8)),  # 4 x 8 pixel tiles
    (True, dict(block_rays=32, image_width=8)),
    (False, dict(block_rays=32, corners="grid")),  # corners read from the padded grid itself
    (True, dict(block_rays=32, image_width=8, corners="grid")),
    (False, dict(block_rays=32, corners="packed_vec")),  # one (rays, 8) load, summed by reduction
    (True, dict(block_rays=32, image_width=8, corners="packed_vec")),
])
def test_march_matches_xla(binary, layout):
  occ = _occupancy(1, binary)
  height, width = (16, 8) if "image_width" in layout else (12, 10)
  rays = _stacked_rays(_cameras(2, 4, height, width))
  march = jax.jit(jax.vmap(lambda o, d, z, f: pp.march(occ, GRID, o, d, z, f, arith="exact", **layout)))
  want = _reference_views(occ, *rays)
  _assert_march_equal(march(*rays), want)
  assert np.sum(np.asarray(want.mask) > 0) > 0  # the cameras do see the grid


# arith="fast" rounds its voxel coordinates (a + d b) and its sums differently: a coordinate off by
# float32 eps * |u| (~2e-6 voxels at u = 16) moves U by as much times its slope (<= 1 per voxel).
FAST_TOL = 1e-5


@pytest.mark.parametrize("binary,layout", [
    (False, dict(block_rays=32, arith="fast")),  # packed corners, 1-D blocks, last one padded
    (True, dict(block_rays=32, image_width=8, arith="fast")),  # tiles; a binary grid's near-ties
    (False, dict(block_rays=32, image_width=8, corners="grid", arith="fast")),
])
def test_march_fast_arith_matches_xla_to_rounding(binary, layout):
  """Reductions agree to rounding; an arg may pick another sample of a near-tie, so each arg is
  checked by the value the reference's own trilinear sampling gives at the sample it names."""
  occ = _occupancy(1, binary)
  height, width = (16, 8) if "image_width" in layout else (12, 10)
  origin, dirs, depths, far = rays = _stacked_rays(_cameras(2, 4, height, width))
  got = jax.jit(jax.vmap(lambda o, d, z, f: pp.march(occ, GRID, o, d, z, f, **layout)))(*rays)
  want = _reference_views(occ, *rays)
  for name in ("mask", "hard", "blend"):
    np.testing.assert_allclose(np.asarray(getattr(got, name)), np.asarray(getattr(want, name)),
                               rtol=FAST_TOL, atol=FAST_TOL, err_msg=name)
  flat = projector._pad_flat(occ)

  def at(arg):  # (views, rays) depth and U of the reference at sample ``arg`` of each ray
    d = jnp.take_along_axis(depths, arg, axis=1)
    u = projector.trilinear_flat(flat, GRID.resolution, GRID, origin[:, None] + d[..., None] * dirs)
    return d, u

  _, u = at(got.mask_arg)
  np.testing.assert_allclose(np.asarray(u), np.asarray(want.mask), atol=FAST_TOL)
  d, u = at(got.blend_arg)
  np.testing.assert_allclose(np.asarray(far[:, None] + u * (d - far[:, None])),
                             np.asarray(want.blend), atol=FAST_TOL)
  assert np.sum(np.asarray(want.mask) > 0) > 0


def test_march_fast_arith_skips_rays_that_miss():
  occ = _occupancy(3)
  cam = _camera(CENTER + [0.3, 0.0, 0.0], CENTER + [0.6, 0.0, 0.0])
  origin, dirs, depths, far = _rays(cam)
  got = pp.march(occ, GRID, origin, dirs, depths, far, block_rays=32, arith="fast")
  assert np.all(np.asarray(got.mask) == 0.0)
  assert np.all(np.asarray(got.blend) == np.float32(far))


def test_pack_cells_holds_each_cells_corners():
  occ = _occupancy(3)
  R, C = GRID.resolution, GRID.resolution + 1
  table = np.asarray(pp._pack_cells(occ)).reshape(C, C, C, 8)
  padded = np.pad(np.asarray(occ), 1)
  for cell in [(0, 0, 0), (3, 7, 1), (R, R, R), (R, 0, 5)]:
    for k, (_, dx, dy, dz) in enumerate(pp._corner_terms(pp._geo(GRID))):
      assert table[cell][k] == padded[cell[0] + dx, cell[1] + dy, cell[2] + dz]


def test_march_skips_rays_that_miss():
  """A camera looking away from the grid gives empty rays (mask 0, depth Z_far)."""
  occ = _occupancy(3)
  cam = _camera(CENTER + [0.3, 0.0, 0.0], CENTER + [0.6, 0.0, 0.0])
  origin, dirs, depths, far = _rays(cam)
  got = pp.march(occ, GRID, origin, dirs, depths, far, block_rays=32, arith="exact")
  _assert_march_equal(got, _reference(occ, cam))
  assert np.all(np.asarray(got.mask) == 0.0)
  assert np.all(np.asarray(got.blend) == np.float32(far))


def test_march_vmap_jit():
  """Batch x views: jit(vmap(vmap(march))) with the occupancy unbatched in the inner vmap."""
  B, V = 2, 3
  occs = jnp.stack([_occupancy(10 + b) for b in range(B)])
  cams = [_cameras(20 + b, V) for b in range(B)]
  rays = [[_rays(c) for c in row] for row in cams]
  stack = lambda k: jnp.stack([jnp.stack([r[k] for r in row]) for row in rays])
  origin, dirs, depths, far = (stack(k) for k in range(4))

  def one(occ, o, d, z, f):
    return pp.march(occ, GRID, o, d, z, f, block_rays=64, arith="exact")

  f = jax.jit(jax.vmap(jax.vmap(one, in_axes=(None, 0, 0, 0, 0))))
  got = f(occs, origin, dirs, depths, far)
  for b in range(B):
    for v in range(V):
      _assert_march_equal(jax.tree.map(lambda x: x[b, v], got), _reference(occs[b], cams[b][v]))


def test_scatter_one_sample_matches_xla():
  occ = _occupancy(4)
  origin, dirs, depths, far = _stacked_rays(_cameras(5, 3))
  ref = _reference_views(occ, origin, dirs, depths, far)
  g = jnp.asarray(np.random.default_rng(6).normal(size=ref.mask.shape), jnp.float32)
  R = GRID.resolution
  want_f = jax.jit(jax.vmap(lambda *a: projector._scatter_one_sample(R, GRID, *a)))
  got_f = jax.jit(jax.vmap(lambda *a: pp.scatter_one_sample(R, GRID, *a, block_rays=32)))
  for arg in (ref.mask_arg, ref.blend_arg):
    want = want_f(origin, dirs, depths, arg, g)
    got = got_f(origin, dirs, depths, arg, g)
    assert float(jnp.max(jnp.abs(want))) > 0.0
    np.testing.assert_allclose(np.asarray(got), np.asarray(want), rtol=1e-5, atol=1e-5)


def test_scatter_one_sample_vmap_accumulates():
  """Under vmap each camera gets its own zero-initialised buffer."""
  occ = _occupancy(7)
  cams = _cameras(8, 2)
  rays = [_rays(c) for c in cams]
  args = jnp.stack([_reference(occ, c).mask_arg for c in cams])
  g = jnp.ones(args.shape, jnp.float32)
  origin, dirs, depths = (jnp.stack([r[k] for r in rays]) for k in range(3))
  f = jax.vmap(lambda o, d, z, a, gg: pp.scatter_one_sample(GRID.resolution, GRID, o, d, z, a, gg,
                                                            block_rays=64))
  got = jax.jit(f)(origin, dirs, depths, args, g)
  for i in range(2):
    want = projector._scatter_one_sample(GRID.resolution, GRID, origin[i], dirs[i], depths[i],
                                         args[i], g[i])
    np.testing.assert_allclose(np.asarray(got[i]), np.asarray(want), rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("depth_mode,arith", [("blend", "exact"), ("hard", "exact"),
                                              ("blend", "fast")])
def test_project_pallas_equals_xla_with_gradients(depth_mode, arith, monkeypatch):
  """project(impl="pallas") with the kernel's arithmetic (its DEFAULT_ARITH) set each way."""
  monkeypatch.setattr(pp, "DEFAULT_ARITH", arith)
  tol = TOL if arith == "exact" else FAST_TOL
  B, V = 2, 2
  occs = jnp.stack([_occupancy(30 + b) for b in range(B)])
  cams = [_cameras(40 + b, V) for b in range(B)]
  view = jnp.stack([jnp.stack([c.view for c in row]) for row in cams])
  proj = jnp.stack([jnp.stack([c.projection for c in row]) for row in cams])
  h, w = cams[0][0].height, cams[0][0].width
  rng = np.random.default_rng(50)
  wd = jnp.asarray(rng.normal(size=(B, V, h, w)), jnp.float32)
  wm = jnp.asarray(rng.normal(size=(B, V, h, w)), jnp.float32)

  def loss(occ, impl):
    def one(o, vw, pr):
      cam = geometry.Camera(view=vw, projection=pr, height=h, width=w)
      return projector.project(o, cam, GRID, num_samples=D, depth_mode=depth_mode, impl=impl)
    out = jax.vmap(jax.vmap(one, in_axes=(None, 0, 0)))(occ, view, proj)
    return jnp.sum(out.depth * wd) + jnp.sum(out.mask * wm), out

  (lx, ox), gx = jax.jit(jax.value_and_grad(lambda o: loss(o, "xla"), has_aux=True))(occs)
  (lp, op), gp = jax.jit(jax.value_and_grad(lambda o: loss(o, "pallas"), has_aux=True))(occs)
  np.testing.assert_allclose(np.asarray(op.depth), np.asarray(ox.depth), rtol=tol, atol=tol)
  np.testing.assert_allclose(np.asarray(op.mask), np.asarray(ox.mask), rtol=tol, atol=tol)
  np.testing.assert_allclose(float(lp), float(lx), rtol=1e-5)
  assert float(jnp.max(jnp.abs(gx))) > 0.0
  np.testing.assert_allclose(np.asarray(gp), np.asarray(gx), rtol=1e-5, atol=1e-5)


def test_errors():
  occ = _occupancy(0)
  origin, dirs, depths, far = _rays(_cameras(0, 1)[0])
  with pytest.raises(ValueError, match="occupancy"):
    pp.march(occ[None], GRID, origin, dirs, depths, far)
  with pytest.raises(ValueError, match="batched"):
    pp.march(occ, GRID, origin, dirs[None], depths, far)
  with pytest.raises(ValueError, match="power of two"):
    pp.march(occ, GRID, origin, dirs, depths, far, block_rays=48)
  with pytest.raises(ValueError, match="image_width"):
    pp.march(occ, GRID, origin, dirs, depths, far, image_width=7)
  with pytest.raises(ValueError, match="corners must be one of"):
    pp.march(occ, GRID, origin, dirs, depths, far, corners="texture")
  with pytest.raises(ValueError, match="arith must be one of"):
    pp.march(occ, GRID, origin, dirs, depths, far, arith="approximate")
  with pytest.raises(ValueError, match="one by one"):
    pp.march(occ, GRID, origin, dirs, depths, far, arith="fast", corners="packed_vec")
  with pytest.raises(ValueError, match="one entry per ray"):
    pp.scatter_one_sample(GRID.resolution, GRID, origin, dirs, depths,
                          jnp.zeros((3,), jnp.int32), jnp.zeros((3,), jnp.float32))
