"""RGBD + silhouette of a static scene from the paper's camera rig, by ray casting in MuJoCo.

No OpenGL: every pixel's ray (``geometry.pixel_rays``: through the pixel centre, scaled to unit
depth) is cast with ``mujoco.mj_multiRay`` against the table (geom group 0) and the object's
concave visual mesh (group 2); the convex collision pieces (group 1) are not seen. MuJoCo
intersects a mesh geom's own triangles (not its convex hull), so a bowl's cavity is visible, and
it returns the hit triangle's normal.

* depth (H, W) float32: positive metric distance along the optical axis (the projector's
  convention). Because the rays have unit depth, the hit parameter *is* that depth, exactly.
  Pixels that hit nothing, or hit beyond Z_far, are Z_far. Near-plane clipping is not modelled:
  a surface nearer than Z_near is drawn at its true depth rather than clipped away.
* mask (H, W) uint8 in {0, 1}: the pixel's first hit (within Z_far) is the object's visual mesh.
* rgb (H, W, 3) uint8: Lambert + ambient shading of the hit geom's colour with the hit triangle's
  normal (turned towards the camera) under the scene's directional light; background black.

One caveat of MuJoCo's ray code, worked around here: a ray with an exact zero direction component
can slip through a mesh when it grazes a bounding-box face of the mesh's BVH (0/0 in the slab test),
so such components are nudged to 1e-12 (a change of depth far below float32 resolution).

A second backend, ``backend="mjx"``, casts the same rays with ``mujoco.mjx.ray`` in JAX (vmapped over
pixels); see :func:`render_views_mjx`.
"""

from __future__ import annotations

import hashlib
import math

import mujoco
import numpy as np

from dggn_jax.geometry import Camera
from dggn_jax.objects.asset import ObjectAsset
from dggn_jax.scene import TABLE_GROUP, VISUAL_GROUP, ObjectPose, scene_spec

AMBIENT = 0.3
DIFFUSE = 0.7
BACKGROUND = (0, 0, 0)
_EPS_DIR = 1e-12
_MJX_CASTS: dict = {}  # (mesh hash, chunk) -> compiled caster, oldest first
_MJX_CACHE_SIZE = 8


def render_model(asset: ObjectAsset, pose: ObjectPose, *, for_mjx: bool = False
                 ) -> tuple[mujoco.MjModel, mujoco.MjData, int]:
  """Compiled scene (table + visual mesh, no collision pieces) at ``pose``, its data after
  mj_forward, and the object visual geom's id.

  ``for_mjx`` adds one unused material: mjx.ray (3.17) indexes ``mat_rgba`` unconditionally and
  fails on a model without materials.
  """
  spec = scene_spec(asset, pose, collision=False, visual=True)
  if for_mjx:
    spec.add_material(name="mjx_ray_needs_one_material")
  model = spec.compile()
  data = mujoco.MjData(model)
  mujoco.mj_forward(model, data)
  gid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, "object_visual")
  if gid < 0:
    raise ValueError("scene model has no 'object_visual' geom")
  return model, data, int(gid)


def pixel_rays_np(view: np.ndarray, projection: np.ndarray, height: int, width: int
                  ) -> tuple[np.ndarray, np.ndarray]:
  """NumPy float64 twin of ``geometry.pixel_rays``: origin (3,), unit-depth directions (H, W, 3)."""
  view = np.asarray(view, np.float64)
  P = np.asarray(projection, np.float64)
  if view.shape != (4, 4) or P.shape != (4, 4):
    raise ValueError(f"view and projection must be (4, 4), got {view.shape}, {P.shape}")
  x_n = 2.0 * (np.arange(width) + 0.5) / width - 1.0
  y_n = 1.0 - 2.0 * (np.arange(height) + 0.5) / height
  x_e = (x_n + P[0, 2]) / P[0, 0]
  y_e = (y_n + P[1, 2]) / P[1, 1]
  xx, yy = np.meshgrid(x_e, y_e)
  d_cam = np.stack([xx, yy, -np.ones_like(xx)], axis=-1)
  R, t = view[:3, :3], view[:3, 3]  # T_cam_world
  return -R.T @ t, d_cam @ R  # T_world_cam = [R^T, -R^T t]; d_world = R^T d_cam


def rig_cameras_np(rig, rng: np.random.Generator, center: np.ndarray
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
  """NumPy twin of ``CameraRig.sample_cameras`` (same random draws, same matrices to float32).

  No JAX, so it is cheap inside worker processes. Returns views (V, 4, 4) = T_cam_world,
  projections (V, 4, 4) and the (V, 2) azimuth/elevation degrees, elevation-major.
  """
  angles = rig.view_angles_deg()
  n = len(angles)
  dist = rng.uniform(*rig.distance_range, size=n)
  targets = np.asarray(center, np.float64)[None] + rng.normal(0.0, rig.target_std, size=(n, 3))
  az, el = np.radians(angles[:, 0]), np.radians(angles[:, 1])
  eyes = targets + dist[:, None] * np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az),
                                             np.sin(el)], axis=-1)
  f = 1.0 / math.tan(0.5 * math.radians(rig.fovy_deg))
  near, far = rig.near, rig.far
  proj = np.array([[f * rig.height / rig.width, 0, 0, 0], [0, f, 0, 0],
                   [0, 0, (far + near) / (near - far), 2 * far * near / (near - far)],
                   [0, 0, -1, 0]], np.float64)
  views = np.zeros((n, 4, 4))
  up = np.array([0.0, 0.0, 1.0])
  for i in range(n):
    fwd = targets[i] - eyes[i]
    fwd /= np.linalg.norm(fwd)
    side = np.cross(fwd, up)
    if np.linalg.norm(side) < 1e-6:
      side = np.cross(fwd, np.array([0.0, 1.0, 0.0]))
    side /= np.linalg.norm(side)
    R = np.stack([side, np.cross(side, fwd), -fwd], axis=1)  # T_world_cam rotation
    views[i, :3, :3] = R.T
    views[i, :3, 3] = -R.T @ eyes[i]
    views[i, 3, 3] = 1.0
  return (views.astype(np.float32), np.broadcast_to(proj, (n, 4, 4)).astype(np.float32),
          angles.astype(np.float32))


def _clip_planes(projection: np.ndarray) -> tuple[float, float]:
  p22, p23 = float(projection[2, 2]), float(projection[2, 3])
  return p23 / (p22 - 1.0), p23 / (p22 + 1.0)


def _light_dir(model: mujoco.MjModel) -> np.ndarray:
  """Unit direction (3,) the scene's first light shines along (world frame), or straight down."""
  if model.nlight == 0:
    return np.array([0.0, 0.0, -1.0])
  d = np.asarray(model.light_dir[0], np.float64)
  return d / np.linalg.norm(d)


def shade(geom_rgb: np.ndarray, normals: np.ndarray, dirs: np.ndarray, hit: np.ndarray,
          light_dir: np.ndarray) -> np.ndarray:
  """Lambert + ambient colours (N, 3) uint8.

  geom_rgb (N, 3) in [0, 1]; normals (N, 3) unit; dirs (N, 3) ray directions; hit (N,) bool.
  Normals are turned to face the camera (a mesh seen from inside, e.g. a bowl's cavity, is lit
  as its inner surface).
  """
  n = np.where((np.sum(normals * dirs, axis=-1) > 0)[:, None], -normals, normals)
  lambert = np.clip(-(n @ light_dir), 0.0, 1.0)
  c = geom_rgb * (AMBIENT + DIFFUSE * lambert)[:, None]
  c = np.where(hit[:, None], c, np.asarray(BACKGROUND, np.float64) / 255.0)
  return np.clip(np.round(c * 255.0), 0, 255).astype(np.uint8)


def cast_rays(model: mujoco.MjModel, data: mujoco.MjData, origin: np.ndarray, dirs: np.ndarray,
              groups=(TABLE_GROUP, VISUAL_GROUP)) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
  """Cast rays from ``origin`` (3,) along ``dirs`` (N, 3) at the geoms of ``groups`` (by default the
  table and the visual mesh, groups 0 and 2).

  Returns dist (N,) in units of each direction's length (-1 = no hit), geomid (N,) int32 (-1 = no
  hit) and the hit surfaces' world normals (N, 3). Exact-zero direction components are nudged to
  1e-12 (see the module doc).
  """
  vec = np.array(dirs, np.float64).reshape(-1, 3)
  if not np.all(np.isfinite(vec)) or np.any(np.all(vec == 0.0, axis=1)):
    raise ValueError("ray directions must be finite and non-zero")
  vec[vec == 0.0] = _EPS_DIR
  n = len(vec)
  geomid = np.empty(n, np.int32)
  dist = np.empty(n, np.float64)
  normal = np.empty(3 * n, np.float64)
  group_mask = np.zeros(6, np.uint8)
  group_mask[list(groups)] = 1
  mujoco.mj_multiRay(model, data, np.asarray(origin, np.float64).reshape(3), vec.ravel(), group_mask, 1,
                     -1, geomid, dist, normal, n, mujoco.mjMAXVAL)
  return dist, geomid, normal.reshape(n, 3)


def render_view(model: mujoco.MjModel, data: mujoco.MjData, object_geom: int, view: np.ndarray,
                projection: np.ndarray, height: int, width: int
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
  """rgb (H, W, 3) uint8, depth (H, W) float32, mask (H, W) uint8 of one camera (C MuJoCo rays)."""
  origin, dirs = pixel_rays_np(view, projection, height, width)
  _, far = _clip_planes(np.asarray(projection, np.float64))
  vec = dirs.reshape(-1, 3)
  dist, geomid, normal = cast_rays(model, data, origin, vec)
  hit = (geomid >= 0) & (dist >= 0) & (dist <= far)
  depth = np.where(hit, dist, far)
  mask = hit & (geomid == object_geom)
  rgb_geom = model.geom_rgba[np.where(hit, geomid, 0), :3].astype(np.float64)
  rgb = shade(rgb_geom, normal, vec, hit, _light_dir(model))
  return (rgb.reshape(height, width, 3), depth.reshape(height, width).astype(np.float32),
          mask.reshape(height, width).astype(np.uint8))


def _camera_arrays(cameras: Camera) -> tuple[np.ndarray, np.ndarray, int, int]:
  views = np.asarray(cameras.view, np.float32)
  projs = np.asarray(cameras.projection, np.float32)
  if views.ndim == 2:
    views, projs = views[None], projs[None]
  if views.ndim != 3 or views.shape[1:] != (4, 4) or projs.shape != views.shape:
    raise ValueError(f"cameras must hold views/projections (V, 4, 4), got {views.shape}, {projs.shape}")
  if not (np.all(np.isfinite(views)) and np.all(np.isfinite(projs))):
    raise ValueError("camera matrices hold non-finite values")
  return views, projs, int(cameras.height), int(cameras.width)


def render_views(asset: ObjectAsset, pose: ObjectPose, cameras: Camera, *,
                 backend: str = "mujoco") -> dict[str, np.ndarray]:
  """Render the object at ``pose`` on the table from every camera of ``cameras``.

  cameras: a Camera whose view/projection are (V, 4, 4) (a batch, e.g. ``rig.sample_cameras``)
  or (4, 4). Returns dict(rgb uint8 (V, H, W, 3), depth float32 (V, H, W), mask uint8 (V, H, W),
  view float32 (V, 4, 4), projection float32 (V, 4, 4)).
  """
  views, projs, H, W = _camera_arrays(cameras)
  if backend == "mjx":
    return render_views_mjx(asset, pose, cameras)
  if backend != "mujoco":
    raise ValueError(f"backend must be 'mujoco' or 'mjx', got {backend!r}")
  model, data, gid = render_model(asset, pose)
  out = [render_view(model, data, gid, v, p, H, W) for v, p in zip(views, projs)]
  return {"rgb": np.stack([o[0] for o in out]), "depth": np.stack([o[1] for o in out]),
          "mask": np.stack([o[2] for o in out]), "view": views, "projection": projs}


def render_scene(scene, asset: ObjectAsset, cameras: Camera, *, backend: str = "mujoco"
                 ) -> dict[str, np.ndarray]:
  """``render_views`` of a ``scenes.Scene`` (checks that ``asset`` is the scene's object)."""
  if asset.name != scene.object_name:
    raise ValueError(f"scene {scene.scene_id!r} shows {scene.object_name!r}, got asset {asset.name!r}")
  return render_views(asset, scene.pose, cameras, backend=backend)


# --------------------------------------------------------------------------------------------------
# The MJX backend: mujoco.mjx.ray vmapped over pixels
# --------------------------------------------------------------------------------------------------


def mjx_depth_fn(model: mujoco.MjModel, data: mujoco.MjData, *, chunk: int = 16384):
  """A jitted ``cast(origins (N, 3), dirs (N, 3), geom_xpos (G, 3), geom_xmat (G, 3, 3))
  -> (dist (N,), geomid (N,))`` over the table and visual mesh, with ``mujoco.mjx.ray`` vmapped over
  ``chunk`` rays at a time (a ``lax.map`` over chunks).

  The model (mesh, geom types) is baked in; the geom poses are arguments, so one compilation
  serves every scene of one object. mjx.ray tests every ray against every triangle (no BVH), so
  work and memory grow as rays x triangles; ``chunk`` bounds the memory.
  """
  import jax
  import jax.numpy as jnp
  from dggn_jax.mjx_import import mjx

  groups = [0] * 6
  groups[TABLE_GROUP] = groups[VISUAL_GROUP] = 1
  mx = mjx.put_model(model)
  dx = mjx.put_data(model, data)

  @jax.jit
  def cast(origins, dirs, geom_xpos, geom_xmat):
    # Full float32 matmuls: GPUs default to TF32 (~1e-3 relative), which moves hits by millimetres.
    with jax.default_matmul_precision("highest"):
      d = dx.replace(geom_xpos=geom_xpos, geom_xmat=geom_xmat)
      one = lambda o, v: mjx.ray(mx, d, o, v, geomgroup=tuple(groups), flg_static=True)
      n = dirs.shape[0]
      pad = (-n) % chunk
      o = jnp.concatenate([origins, jnp.tile(origins[:1], (pad, 1))]).reshape(-1, chunk, 3)
      v = jnp.concatenate([dirs, jnp.tile(dirs[:1], (pad, 1))]).reshape(-1, chunk, 3)
      dist, gid = jax.lax.map(lambda ov: jax.vmap(one)(ov[0], ov[1]), (o, v))
      return dist.reshape(-1)[:n], gid.reshape(-1)[:n]

  return cast


def _normals_from_depth(depth: np.ndarray, dirs: np.ndarray, origin: np.ndarray) -> np.ndarray:
  """Per-pixel world normals (H, W, 3) from a depth image by central differences of the 3D points."""
  pts = origin + depth[..., None] * dirs
  gx = np.gradient(pts, axis=1)
  gy = np.gradient(pts, axis=0)
  n = np.cross(gx, gy)
  return n / np.maximum(np.linalg.norm(n, axis=-1, keepdims=True), 1e-12)


def render_views_mjx(asset: ObjectAsset, pose: ObjectPose, cameras: Camera, *, chunk: int = 16384,
                     cast=None) -> dict[str, np.ndarray]:
  """Like ``render_views`` with rays cast by ``mujoco.mjx.ray`` (JAX; runs on the GPU if present).

  All views' rays go in one call. Depth and mask are the same rays as the C backend's; normals
  come from the depth image by finite differences (mjx.ray returns no normal), so RGB differs
  slightly at depth edges. ``cast`` (from ``mjx_depth_fn`` of any scene of the same asset) may be
  passed in to reuse its compilation.
  """
  import jax.numpy as jnp

  views, projs, H, W = _camera_arrays(cameras)
  model, data, gid = render_model(asset, pose, for_mjx=True)
  if cast is None:
    key = (hashlib.sha1(np.ascontiguousarray(asset.visual_vertices, np.float64).tobytes()
                        + np.ascontiguousarray(asset.visual_faces, np.int64).tobytes()).hexdigest(), chunk)
    if key not in _MJX_CASTS:
      if len(_MJX_CASTS) >= _MJX_CACHE_SIZE:
        _MJX_CASTS.pop(next(iter(_MJX_CASTS)))
      _MJX_CASTS[key] = mjx_depth_fn(model, data, chunk=chunk)
    cast = _MJX_CASTS[key]
  light = _light_dir(model)
  rays = [pixel_rays_np(v, p, H, W) for v, p in zip(views, projs)]
  origins = np.concatenate([np.broadcast_to(o, (H * W, 3)) for o, _ in rays])
  vec = np.concatenate([d.reshape(-1, 3) for _, d in rays])
  vec[vec == 0.0] = _EPS_DIR
  dist, geomid = cast(jnp.asarray(origins, jnp.float32), jnp.asarray(vec, jnp.float32),
                      jnp.asarray(data.geom_xpos, jnp.float32),
                      jnp.asarray(data.geom_xmat.reshape(-1, 3, 3), jnp.float32))
  dist = np.asarray(dist, np.float64).reshape(len(views), H * W)
  geomid = np.asarray(geomid).reshape(len(views), H * W)
  rgbs, depths, masks = [], [], []
  for i, (p, (origin, dirs)) in enumerate(zip(projs, rays)):
    _, far = _clip_planes(np.asarray(p, np.float64))
    hit = (geomid[i] >= 0) & (dist[i] >= 0) & (dist[i] <= far)
    depth = np.where(hit, dist[i], far).reshape(H, W)
    normals = _normals_from_depth(depth, dirs, origin).reshape(-1, 3)
    rgb_geom = model.geom_rgba[np.where(hit, geomid[i], 0), :3].astype(np.float64)
    rgbs.append(shade(rgb_geom, normals, dirs.reshape(-1, 3), hit, light).reshape(H, W, 3))
    depths.append(depth.astype(np.float32))
    masks.append((hit & (geomid[i] == gid)).reshape(H, W).astype(np.uint8))
  return {"rgb": np.stack(rgbs), "depth": np.stack(depths), "mask": np.stack(masks), "view": views,
          "projection": projs}
