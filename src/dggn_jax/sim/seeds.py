"""Seed grasps, the stand-in for the paper's VR demonstrations, and the appendix's perturbations.

``antipodal_seeds`` samples points on the object's *visual* mesh (world frame, static scene), casts
a ray along the inward normal to the opposite surface and keeps pairs that a parallel-jaw gripper
could squeeze: the opposite normal lies within the friction cone of the line between the points
(the first point's cone holds by construction, the ray runs along its normal), and the width fits
the opening with a margin. The grasp centre is the pair's midpoint, the closing axis (+x) the line
between them; the approach (+z) is chosen among ``approach_angles`` rotations about that axis,
keeping approaches from above or the side (``approach[2] <= max_approach_up``) whose open gripper
does not collide with object or table (``reference.initial_collision`` on the trial model); one of
the admissible ones is drawn at random.

``top_pinch_seeds`` adds the grasp a person makes from above: the pads close across the material
under a point seen from above (a plate's or cup's rim, a knob, a handle's bar). ``verified_seeds``
(``LabelJob.verify_seeds``) draws candidates of both families and keeps those whose unperturbed
grasp succeeds in the C MuJoCo trial, as a human demonstration does.

``perturb`` is the appendix: position ~ N(seed, pos_std) per axis, orientation ~ N(seed, rot_std)
per Euler angle (intrinsic x-y-z, radians), ``per_seed`` draws per seed.
"""

from __future__ import annotations

import math

import mujoco
import numpy as np

from dggn_jax.objects.asset import ObjectAsset
from dggn_jax.scene import ObjectPose
from dggn_jax.sim.model import TrialModel
from dggn_jax.sim.reference import initial_collision, run_reference

POS_STD = 0.05  # m (paper appendix)
ROT_STD = math.radians(20.0)  # rad, per Euler angle (paper appendix)


def _quat_to_mat(q) -> np.ndarray:
  w, x, y, z = np.asarray(q, np.float64) / np.linalg.norm(q)
  return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                   [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                   [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


def mat_to_euler(R: np.ndarray) -> np.ndarray:
  """Intrinsic x-y-z Euler angles (3,) of R (3, 3) (NumPy twin of dggn_jax.geometry.mat_to_euler)."""
  b = np.arcsin(np.clip(R[0, 2], -1.0, 1.0))
  return np.array([np.arctan2(-R[1, 2], R[2, 2]), b, np.arctan2(-R[0, 1], R[0, 0])])


def world_mesh(asset: ObjectAsset, pose: ObjectPose) -> tuple[np.ndarray, np.ndarray]:
  """Visual mesh vertices (V, 3) in the world frame at ``pose`` and faces (F, 3)."""
  R = _quat_to_mat(pose.quat)
  return np.asarray(asset.visual_vertices) @ R.T + np.asarray(pose.pos), np.asarray(asset.visual_faces)


def sample_surface(verts: np.ndarray, faces: np.ndarray, n: int, rng: np.random.Generator):
  """Area-uniform surface samples: points (n, 3), outward unit face normals (n, 3), face ids (n,)."""
  tri = verts[faces]
  cross = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
  area = 0.5 * np.linalg.norm(cross, axis=1)
  face = rng.choice(len(faces), size=n, p=area / area.sum())
  r1, r2 = rng.random(n), rng.random(n)
  s = np.sqrt(r1)
  bary = np.stack([1 - s, s * (1 - r2), s * r2], 1)
  points = np.einsum("nk,nkd->nd", bary, tri[face])
  normals = cross[face] / np.linalg.norm(cross[face], axis=1, keepdims=True)
  return points, normals, face


def first_hits(origins: np.ndarray, dirs: np.ndarray, verts: np.ndarray, faces: np.ndarray,
               chunk: int = 256):
  """Nearest ray-triangle hit (Moller-Trumbore) of rays (n, 3) + (n, 3): distance (n,) (inf if
  none) and face id (n,) (-1 if none). Dense over triangles; fine for meshes of a few thousand."""
  tri = verts[faces]
  v0, e1, e2 = tri[:, 0], tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
  t_best = np.full(len(origins), np.inf)
  f_best = np.full(len(origins), -1)
  for i in range(0, len(origins), chunk):
    o, d = origins[i:i + chunk, None], dirs[i:i + chunk, None]
    p = np.cross(d, e2)
    det = np.einsum("rfd,fd->rf", p, e1)
    ok = np.abs(det) > 1e-12
    inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
    s = o - v0
    u = np.einsum("rfd,rfd->rf", s, p) * inv
    q = np.cross(s, e1)
    v = np.einsum("rd,rfd->rf", d[:, 0], q) * inv
    t = np.einsum("fd,rfd->rf", e2, q) * inv
    hit = ok & (u >= 0) & (v >= 0) & (u + v <= 1) & (t > 1e-6)
    t = np.where(hit, t, np.inf)
    j = np.argmin(t, axis=1)
    t_best[i:i + chunk] = t[np.arange(len(j)), j]
    f_best[i:i + chunk] = np.where(np.isfinite(t_best[i:i + chunk]), j, -1)
  return t_best, f_best


def antipodal_pairs(verts: np.ndarray, faces: np.ndarray, n: int, rng: np.random.Generator, *,
                    friction: float, max_width: float, min_width: float = 0.003):
  """Antipodal contact pairs from ``n`` surface samples: p (k, 3), q (k, 3), their outward
  normals n_p, n_q (k, 3). Kept: q is the first surface hit going from p along -n_p, the width
  |q - p| is in [min_width, max_width] and n_q . (q - p)/|q - p| >= cos(atan(friction))."""
  p, n_p, _ = sample_surface(verts, faces, n, rng)
  t, f = first_hits(p - 1e-6 * n_p, -n_p, verts, faces)
  keep = (f >= 0) & (t >= min_width) & (t <= max_width)
  p, n_p, t, f = p[keep], n_p[keep], t[keep], f[keep]
  q = p - t[:, None] * n_p
  tri = verts[faces[f]]
  n_q = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
  n_q /= np.linalg.norm(n_q, axis=1, keepdims=True)
  d = -n_p  # unit direction p -> q
  cone = np.einsum("kd,kd->k", n_q, d) >= math.cos(math.atan(friction))
  return p[cone], q[cone], n_p[cone], n_q[cone]


def grasp_rotation(axis: np.ndarray, angle: float) -> np.ndarray:
  """R_world_grasp (3, 3) with +x = ``axis`` (unit) and the approach +z rotated by ``angle`` about
  it, angle 0 being the approach closest to straight down (world -z)."""
  x = axis / np.linalg.norm(axis)
  down = np.array([0.0, 0.0, -1.0])
  u = down - np.dot(down, x) * x
  if np.linalg.norm(u) < 1e-6:  # closing axis vertical: start from world +x
    u = np.array([1.0, 0.0, 0.0]) - x[0] * x
  u /= np.linalg.norm(u)
  v = np.cross(x, u)
  z = math.cos(angle) * u + math.sin(angle) * v
  y = np.cross(z, x)
  return np.stack([x, y, z], axis=1)


def antipodal_seeds(tm: TrialModel, asset: ObjectAsset, num_seeds: int, rng: np.random.Generator, *,
                    samples_per_round: int = 512, max_rounds: int = 8, approach_angles: int = 8,
                    max_approach_up: float = math.sin(math.radians(15.0)),
                    width_margin: float = 0.01,
                    depth_offsets: tuple[float, ...] = (0.0, 0.01, 0.02),
                    max_tries_per_seed: int = 50) -> np.ndarray:
  """Up to ``num_seeds`` collision-free antipodal seed grasps (k, 6) for the static scene of ``tm``.

  ``depth_offsets`` (m): how far the hand may be pulled back along its approach so that the contacts
  sit nearer the fingertips, tried in order (0 first: the contacts at the pads' centres). Shallow
  objects need it: a plate's rim or a lid's knob is lower than half a finger, so a centred grasp
  puts the fingertips into the table or the lid.

  World-frame actions (x, y, z, euler xyz). Fewer than ``num_seeds`` (possibly 0) come back when
  ``max_rounds`` of ``samples_per_round`` surface samples, or ``max_tries_per_seed * num_seeds``
  antipodal pairs, do not yield enough; the caller decides. (A plate lying flat gives thousands of
  pairs across its thin wall, all with a near-vertical closing axis, and every one puts the 20 cm
  palm into the table: measured, 0 seeds; the cap keeps that at about a second, not 30.)
  """
  if num_seeds < 1:
    raise ValueError(f"num_seeds must be >= 1, got {num_seeds}")
  verts, faces = world_mesh(asset, tm.settled_pose)
  max_width = tm.gripper.max_opening - width_margin
  if max_width <= 0:
    raise ValueError(f"width_margin {width_margin} leaves no opening of {tm.gripper.max_opening}")
  check = mujoco.MjData(tm.check_model)
  seeds: list[np.ndarray] = []
  tries = 0
  for _ in range(max_rounds):
    p, q, _, _ = antipodal_pairs(verts, faces, samples_per_round, rng, friction=asset.friction,
                                 max_width=max_width)
    for i in rng.permutation(len(p)):
      tries += 1
      if tries > max_tries_per_seed * num_seeds:  # an object this gripper cannot take (a plate)
        return np.stack(seeds) if seeds else np.zeros((0, 6))
      centre, axis = 0.5 * (p[i] + q[i]), q[i] - p[i]
      offset = rng.uniform(0.0, 2 * math.pi / approach_angles)
      ok = []
      for depth in depth_offsets:  # the first depth with a collision-free approach wins
        for k in range(approach_angles):
          R = grasp_rotation(axis, offset + 2 * math.pi * k / approach_angles)
          if R[2, 2] > max_approach_up:
            continue
          action = np.concatenate([centre - depth * R[:, 2], mat_to_euler(R)])
          if not initial_collision(tm, action, check):
            ok.append(action)
        if ok:
          break
      if ok:
        seeds.append(ok[rng.integers(len(ok))])
        if len(seeds) == num_seeds:
          return np.stack(seeds)
  return np.stack(seeds) if seeds else np.zeros((0, 6))


UP = np.array([0.0, 0.0, 1.0])
AXIS_KINDS = ("radial", "tangential", "random")  # closing axis of a top pinch, drawn uniformly


def _pinch_axes(points: np.ndarray, centre: np.ndarray, rng: np.random.Generator,
                max_tilt: float) -> np.ndarray:
  """Unit closing axes (n, 3) at an azimuth radial or tangential about the vertical line through
  ``centre`` (rims, knobs, handle bars) or random, tilted out of the horizontal by up to
  ``max_tilt`` (rad; a tilted axis clamps a sloped rim across its wall)."""
  n = len(points)
  radial = np.arctan2(points[:, 1] - centre[1], points[:, 0] - centre[0])
  kind = rng.integers(len(AXIS_KINDS), size=n)
  azimuth = np.where(kind == 0, radial, np.where(kind == 1, radial + 0.5 * math.pi,
                                                  rng.uniform(-math.pi, math.pi, n)))
  tilt = rng.uniform(-max_tilt, max_tilt, n)
  return np.stack([np.cos(tilt) * np.cos(azimuth), np.cos(tilt) * np.sin(azimuth), np.sin(tilt)], 1)


def top_pinches(verts: np.ndarray, faces: np.ndarray, centre: np.ndarray, n: int,
                rng: np.random.Generator, *, max_width: float, min_width: float = 0.003,
                max_depth: float = 0.02, max_tip_offset: float = 0.022,
                max_tilt: float = 0.0):
  """Top-down pinch candidates from ``n`` surface samples: grasp centres (k, 3), closing axes (k, 3).

  A sample seen from above (no surface over it) is the top of a rim, knob, lid or handle bar; the
  pinch closes an axis (``_pinch_axes``: horizontal unless ``max_tilt``) at a random depth in
  (0, ``max_depth``] below it, where the chord of material along that axis fits the opening. The
  grasp centre sits on the chord's midpoint raised by up to ``max_tip_offset`` (the contacts
  nearer the fingertips, so a low rim is reached without the tips in the table). Which pinches
  hold is the simulator's call.
  """
  p, _, _ = sample_surface(verts, faces, n, rng)
  depth = rng.uniform(0.0, max_depth, len(p)) + 1e-4
  lift = rng.uniform(0.0, max_tip_offset, len(p))
  t_up, _ = first_hits(p + 1e-6 * UP, np.tile(UP, (len(p), 1)), verts, faces)
  t_down, _ = first_hits(p - 1e-6 * UP, np.tile(-UP, (len(p), 1)), verts, faces)
  keep = np.isinf(t_up) & (t_down > depth)  # seen from above, with material at the pinch depth
  p, depth, lift = p[keep], depth[keep], lift[keep]
  axis = _pinch_axes(p, centre, rng, max_tilt)
  c = p - depth[:, None] * UP
  t_pos, _ = first_hits(c, axis, verts, faces)
  t_neg, _ = first_hits(c, -axis, verts, faces)
  width = t_pos + t_neg
  ok = np.isfinite(width) & (width >= min_width) & (width <= max_width)
  mid = c[ok] + 0.5 * (t_pos[ok] - t_neg[ok])[:, None] * axis[ok] + lift[ok, None] * UP
  return mid, axis[ok]


def top_pinch_seeds(tm: TrialModel, asset: ObjectAsset, num: int, rng: np.random.Generator, *,
                    samples_per_round: int = 512, max_rounds: int = 4,
                    width_margin: float = 0.01) -> np.ndarray:
  """Up to ``num`` collision-free top-down pinches (k, 6): the grasp a person makes on a plate's
  rim, a cup's wall, a lid's knob or a handle's bar, approaching straight down (``top_pinches``)."""
  verts, faces = world_mesh(asset, tm.settled_pose)
  centre = np.asarray(tm.settled_pose.pos, np.float64)
  check = mujoco.MjData(tm.check_model)
  out: list[np.ndarray] = []
  for _ in range(max_rounds):
    mid, axis = top_pinches(verts, faces, centre, samples_per_round, rng,
                            max_width=tm.gripper.max_opening - width_margin)
    for i in rng.permutation(len(mid)):
      action = np.concatenate([mid[i], mat_to_euler(grasp_rotation(axis[i], 0.0))])
      if not initial_collision(tm, action, check):
        out.append(action)
        if len(out) == num:
          return np.stack(out)
  return np.stack(out) if out else np.zeros((0, 6))


def verified_seeds(tm: TrialModel, asset: ObjectAsset, num_seeds: int, rng: np.random.Generator, *,
                   candidates_per_seed: int = 3, max_rounds: int = 4, top_share: float = 0.5,
                   processes: int | None = 1) -> tuple[np.ndarray, dict]:
  """Up to ``num_seeds`` seeds (k, 6) that succeed unperturbed in the C MuJoCo trial on ``tm``, as
  a human demonstration would, and counts {"seed_candidates", "seeds_unverified"}.

  Each round draws ``candidates_per_seed`` collision-free candidates per seed still missing, a
  ``top_share`` of them top-down pinches (``top_pinch_seeds``) and the rest antipodal grasps
  (``antipodal_seeds``), shuffled, and runs them in one ``run_reference`` call; successes are
  kept in that order. At most ``max_rounds`` rounds: an object that none of the candidates takes
  gets fewer seeds (possibly 0). All randomness comes from ``rng``, the labels do not depend on
  ``processes``.
  """
  if num_seeds < 1:
    raise ValueError(f"num_seeds must be >= 1, got {num_seeds}")
  seeds: list[np.ndarray] = []
  tried = failed = 0
  for _ in range(max_rounds):
    want = candidates_per_seed * (num_seeds - len(seeds))
    n_top = int(round(top_share * want))
    top = top_pinch_seeds(tm, asset, n_top, rng) if n_top else np.zeros((0, 6))
    side = antipodal_seeds(tm, asset, want - n_top, rng) if want > n_top else np.zeros((0, 6))
    cand = np.concatenate([top.reshape(-1, 6), side.reshape(-1, 6)])
    if not len(cand):
      break
    cand = cand[rng.permutation(len(cand))]
    ok = np.asarray(run_reference(tm, cand, processes=processes)["success"], bool)
    tried, failed = tried + len(cand), failed + int((~ok).sum())
    seeds.extend(cand[ok][:num_seeds - len(seeds)])
    if len(seeds) == num_seeds:
      break
  counts = {"seed_candidates": tried, "seeds_unverified": failed}
  return (np.stack(seeds) if seeds else np.zeros((0, 6))), counts


def perturb(seeds: np.ndarray, per_seed: int, rng: np.random.Generator, *, pos_std: float = POS_STD,
            rot_std: float = ROT_STD) -> tuple[np.ndarray, np.ndarray]:
  """The appendix's random grasp exploration around each seed.

  seeds: (S, 6). Returns actions (S * per_seed, 6) float64 and seed_index (S * per_seed,) int32,
  seed-major: rows [i * per_seed, (i + 1) * per_seed) belong to seed i.
  """
  seeds = np.asarray(seeds, np.float64)
  if seeds.ndim != 2 or seeds.shape[1] != 6:
    raise ValueError(f"seeds must be (S, 6), got {seeds.shape}")
  if per_seed < 1:
    raise ValueError(f"per_seed must be >= 1, got {per_seed}")
  std = np.array([pos_std] * 3 + [rot_std] * 3)
  noise = rng.standard_normal((len(seeds), per_seed, 6)) * std
  actions = (seeds[:, None, :] + noise).reshape(-1, 6)
  return actions, np.repeat(np.arange(len(seeds), dtype=np.int32), per_seed)


def balanced_selection(success: np.ndarray, valid: np.ndarray, seed_index: np.ndarray,
                       per_seed: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
  """The paper's balanced evaluation set: for each seed, ``per_seed`` valid grasps, half successes.

  From the oversampled perturbations of every seed, draw ``per_seed // 2`` successes and as many
  failures (in_collision grasps are failures, invalid ones are never drawn). A seed with fewer
  than ``per_seed // 2`` of either is **dropped** (the set stays exactly balanced, and the
  dropped seeds are returned so the job can report them). Returns (indices, dropped seed ids).
  """
  if per_seed < 2 or per_seed % 2:
    raise ValueError(f"per_seed must be even and >= 2, got {per_seed}")
  half = per_seed // 2
  chosen, dropped = [], []
  for s in np.unique(seed_index):
    rows = np.flatnonzero((seed_index == s) & valid)
    pos, neg = rows[success[rows]], rows[~success[rows]]
    if len(pos) < half or len(neg) < half:
      dropped.append(int(s))
      continue
    pick = np.concatenate([rng.choice(pos, half, replace=False), rng.choice(neg, half, replace=False)])
    chosen.append(np.sort(pick))
  idx = np.concatenate(chosen) if chosen else np.zeros(0, np.int64)
  return idx, np.array(dropped, np.int64)
