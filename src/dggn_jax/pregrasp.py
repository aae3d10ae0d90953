"""The paper's pre-grasp image: the static scene's RGBD with the open gripper drawn in at its pose.

In the paper the outcome network's state encoder sees the scene as the gripper is about to close
(Fig. 2). Casting every pixel again per grasp in MuJoCo would cost a ray cast of the whole image
per grasp and view (2.6 ms each on a CPU core; ~160K grasps x 32 views at paper scale), so the
gripper, three boxes (``sim.gripper.open_boxes``: palm and the two open finger pads), is
ray-traced analytically in JAX and composited over the static scene's depth with a z-test, inside
the jitted network. Nothing is stored per grasp and the static scene's renders serve both the shape
network (which sees the static scene, as in the paper) and the state encoder.

It is exact: the same pixel rays (``geometry.pixel_rays``), the same boxes and colours as the
simulated gripper and the same Lambert + ambient shading and light as ``dggn_jax.render`` (tested
against a MuJoCo ray cast of the scene with the gripper added). What the gripper would occlude of
the object stays hidden, and where the scene is nearer than the gripper the scene shows.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from dggn_jax import geometry
from dggn_jax.render import AMBIENT, DIFFUSE
from dggn_jax.scene import LIGHT_DIR
from dggn_jax.sim.gripper import GripperSpec, open_boxes

_EPS_DIR = 1e-12  # exact-zero ray components are nudged as render.cast_rays does


def _box_arrays(gripper: GripperSpec):
  boxes = open_boxes(gripper)
  centre = np.array([b[1] for b in boxes], np.float32)
  half = np.array([b[2] for b in boxes], np.float32)
  rgb = np.array([b[3][:3] for b in boxes], np.float32)
  return centre, half, rgb


def gripper_image(camera: geometry.Camera, action: jax.Array, gripper: GripperSpec = GripperSpec()):
  """The open gripper at ``action`` (6,) alone, seen by ``camera``.

  Returns depth (H, W) float32 (metric, along the optical axis; +inf where the gripper is not hit
  in front of the camera) and rgb (H, W, 3) float32 in [0, 1], quantised to 8 bits as the renders
  are, shaded with the scene's light. Unbatched; jit and vmap it.
  """
  geometry._check_shape("action", action, (6,))
  camera.validate()
  centre, half, rgb = _box_arrays(gripper)
  origin, dirs = geometry.pixel_rays(camera)  # world, unit depth: the hit parameter is the depth
  T = geometry.action_to_transform(jnp.asarray(action, jnp.float32))
  R, p = T[:3, :3], T[:3, 3]
  o = R.T @ (origin - p)  # the rays in the grasp frame, where every box is axis-aligned
  d = dirs @ R
  d = jnp.where(d == 0.0, _EPS_DIR, d)
  inv = 1.0 / d  # (H, W, 3)
  t1 = (centre - half - o)[:, None, None, :] * inv  # (boxes, H, W, 3)
  t2 = (centre + half - o)[:, None, None, :] * inv
  t_in, t_out = jnp.minimum(t1, t2), jnp.maximum(t1, t2)
  enter, leave = jnp.max(t_in, axis=-1), jnp.min(t_out, axis=-1)  # (boxes, H, W)
  hit = (leave >= enter) & (leave >= 0.0)
  outside = enter >= 0.0  # a camera inside a box sees the face it leaves through
  t = jnp.where(hit, jnp.where(outside, enter, leave), jnp.inf)
  axis = jnp.where(outside, jnp.argmax(t_in, axis=-1), jnp.argmin(t_out, axis=-1))  # face normal axis
  nearest = jnp.argmin(t, axis=0)  # (H, W)
  depth = jnp.min(t, axis=0)
  ax = jnp.take_along_axis(axis, nearest[None], axis=0)[0]
  normal = R[:, ax].transpose(1, 2, 0)  # (H, W, 3) world normal of the face hit (either sign)
  normal = jnp.where(jnp.sum(normal * dirs, -1, keepdims=True) > 0, -normal, normal)  # towards the camera
  light = jnp.asarray(LIGHT_DIR, jnp.float32) / np.linalg.norm(LIGHT_DIR)
  lambert = jnp.clip(-(normal @ light), 0.0, 1.0)
  colour = jnp.asarray(rgb)[nearest] * (AMBIENT + DIFFUSE * lambert)[..., None]
  colour = jnp.round(jnp.clip(colour, 0.0, 1.0) * 255.0) / 255.0
  return depth, colour


def draw_gripper(rgbd: jax.Array, view: jax.Array, projection: jax.Array, action: jax.Array,
                 gripper: GripperSpec = GripperSpec()) -> jax.Array:
  """The pre-grasp image: network input rgbd (H, W, 4) (``models.preprocess_rgbd`` of the static
  scene seen with view/projection (4, 4)) with the open gripper at ``action`` (6,) drawn in where it
  is nearer than the scene (and within Z_far). Unbatched; jit and vmap it."""
  H, W = rgbd.shape[-3:-1]
  geometry._check_shape("rgbd", rgbd, (H, W, 4))
  near, far = geometry.clip_planes(projection)
  depth, colour = gripper_image(geometry.Camera(view=view, projection=projection, height=H, width=W),
                                action, gripper)
  d = (depth - near) / (far - near) - 0.5  # preprocess_rgbd's depth normalisation
  show = (depth <= far) & (d < rgbd[..., 3])
  return jnp.where(show[..., None], jnp.concatenate([colour - 0.5, d[..., None]], axis=-1), rgbd)
