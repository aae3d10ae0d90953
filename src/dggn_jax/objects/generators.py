"""One procedural generator per category: bottle, bowl, cup, plate, mug, sugarbowl, teapot.

Each generator draws its parameters from a ``numpy.random.Generator`` and returns an
``ObjectAsset`` in the object frame (metres, z-up, base at z = 0, body axis = z axis). Bodies are
revolved profiles; handles, ears and spouts are swept tubes whose ends sink a few millimetres into
the body, so each part is closed and the union renders as one object. Open vessels (cup, mug,
bowl, plate) are modelled with their walls and cavity; bottles, sugar bowls and teapots are closed by
their cap or lid and are solid (their inside is never seen, and a solid is cheaper to collide).

Physical properties (``CATEGORY_PHYSICS``):

* mass = effective density x visual volume, clipped to a per-category range inside 0.1-0.6 kg.
  Ceramic walls (cup, mug, bowl, plate) use 2300 kg/m^3 (porcelain/stoneware). Closed objects
  are mostly air or contents: bottle 350 kg/m^3 (a glass/plastic bottle about a third full),
  sugar bowl 450, teapot 280 (empty ceramic pot), so a 22 cm bottle weighs about 0.3 kg and a
  teapot about 0.45 kg.
* friction (MuJoCo sliding coefficient): glazed ceramic 0.6, glass/plastic bottle 0.5 — values
  for dry glazed ceramic or glass against rubber fingertip pads (0.5-0.7). MuJoCo combines two
  geoms' friction by taking the larger one, so against the table (0.8) these matter only for the
  gripper's pads when those are set lower; the grasp simulator may randomise them further.
"""

from __future__ import annotations

import numpy as np

from dggn_jax.objects.asset import CATEGORIES, ObjectAsset
from dggn_jax.objects.meshing import merge_meshes, polyline_offset, revolve_profile, signed_volume, sweep_tube
from dggn_jax.objects.pieces import hull_volume, solid_pieces, tube_pieces, vessel_pieces

GENERATOR_VERSION = "1"

# category -> (effective density kg/m^3, (min, max) mass kg, friction)
CATEGORY_PHYSICS = {
    "bottle": (350.0, (0.12, 0.50), 0.5),
    "bowl": (2300.0, (0.15, 0.55), 0.6),
    "cup": (2300.0, (0.10, 0.30), 0.6),
    "plate": (2300.0, (0.20, 0.60), 0.6),
    "mug": (2300.0, (0.18, 0.45), 0.6),
    "sugarbowl": (450.0, (0.15, 0.45), 0.6),
    "teapot": (280.0, (0.30, 0.60), 0.6),
}
# An imported mesh of a category of the user's own (no generator): a mostly solid plastic or wooden
# object (600 kg/m^3), clipped to the standard set's overall 0.1-0.6 kg (what the hand can lift);
# friction as the ceramics. `dggn objects import --mass` sets the mass instead.
OTHER_PHYSICS = (600.0, (0.10, 0.60), 0.6)

PALETTE = {
    "bottle": [(0.20, 0.55, 0.30), (0.35, 0.20, 0.10), (0.25, 0.45, 0.75), (0.85, 0.85, 0.80)],
    "bowl": [(0.90, 0.88, 0.82), (0.70, 0.30, 0.25), (0.30, 0.45, 0.60), (0.80, 0.70, 0.40)],
    "cup": [(0.95, 0.95, 0.92), (0.60, 0.75, 0.85), (0.85, 0.55, 0.30), (0.40, 0.60, 0.40)],
    "plate": [(0.95, 0.95, 0.95), (0.85, 0.80, 0.70), (0.55, 0.65, 0.75), (0.75, 0.45, 0.40)],
    "mug": [(0.80, 0.20, 0.20), (0.20, 0.30, 0.60), (0.90, 0.80, 0.30), (0.25, 0.25, 0.25)],
    "sugarbowl": [(0.92, 0.90, 0.85), (0.55, 0.70, 0.80), (0.75, 0.55, 0.65), (0.50, 0.65, 0.45)],
    "teapot": [(0.55, 0.30, 0.20), (0.85, 0.85, 0.80), (0.30, 0.40, 0.55), (0.30, 0.50, 0.45)],
}
OTHER_PALETTE = [(0.60, 0.60, 0.62)]

# Largest distance of any object point from the z axis: the grid is +-0.18 m and scenes jitter the
# placement by ~3 cm, so 0.145 m keeps every object inside.
MAX_RADIUS = 0.145


def _u(rng: np.random.Generator, lo: float, hi: float) -> float:
  return float(rng.uniform(lo, hi))


def _color(rng: np.random.Generator, category: str) -> tuple[float, float, float, float]:
  base = np.array(PALETTE[category][int(rng.integers(len(PALETTE[category])))])
  c = np.clip(base + rng.uniform(-0.05, 0.05, 3), 0.0, 1.0)
  return (round(float(c[0]), 4), round(float(c[1]), 4), round(float(c[2]), 4), 1.0)


def _rim_arc(o: np.ndarray, i: np.ndarray, n: int = 6) -> np.ndarray:
  """Half circle from outer rim point ``o`` to inner ``i`` (exclusive), bulging away from the wall."""
  c, rho = 0.5 * (o + i), 0.5 * np.linalg.norm(o - i)
  e = (o - c) / rho
  d = i - o
  m = np.array([d[1], -d[0]]) / np.linalg.norm(d)
  phi = np.linspace(0.0, np.pi, n + 2)[1:-1]
  return c + rho * (np.cos(phi)[:, None] * e + np.sin(phi)[:, None] * m)


def _dedup(points: np.ndarray, min_step: float = 2e-4) -> np.ndarray:
  keep = [0]
  for k in range(1, len(points)):
    if np.linalg.norm(points[k] - points[keep[-1]]) >= min_step:
      keep.append(k)
  return points[keep]


def vessel_profile(outer: np.ndarray, inner: np.ndarray) -> np.ndarray:
  """Closed (r, z) lathe profile of an open vessel: base, outer wall, rounded rim, inner wall, floor."""
  rim = _rim_arc(outer[-1], inner[-1])
  inner_down = _dedup(inner[::-1])
  return np.concatenate([[[0.0, 0.0]], _dedup(outer), rim, inner_down, [[0.0, inner[0, 1]]]])


def _fit_radius(outer: np.ndarray, inner: np.ndarray, radius: float) -> tuple[np.ndarray, np.ndarray]:
  """Shift the wall radially so the finished profile (with its rounded rim) is exactly ``radius`` wide."""
  delta = radius - vessel_profile(outer, inner)[:, 0].max()
  shift = np.array([delta, 0.0])
  return outer + shift, inner + shift


def _inner_wall(outer: np.ndarray, thickness: float, floor_z: float) -> np.ndarray:
  """Inner wall matched to ``outer`` row by row: offset inward, never below the floor."""
  inner = polyline_offset(outer, thickness)
  low = inner[:, 1] < floor_z
  inner[low, 1] = floor_z
  inner[:, 0] = np.maximum.accumulate(inner[:, 0]) if np.all(np.diff(outer[:, 0]) >= 0) else inner[:, 0]
  return inner


def _asset(name, category, rng, parts, pieces, params) -> ObjectAsset:
  verts, faces = merge_meshes(parts)
  density, (m_lo, m_hi), friction = CATEGORY_PHYSICS[category]
  volume = signed_volume(verts, faces)
  mass = float(np.clip(density * volume, m_lo, m_hi))
  params = {k: (round(v, 6) if isinstance(v, float) else v) for k, v in params.items()}
  return ObjectAsset(name=name, category=category, visual_vertices=verts, visual_faces=faces,
                     pieces=tuple(np.asarray(p, np.float64) for p in pieces), mass=round(mass, 4),
                     friction=friction, rgba=_color(rng, category), params=params)


def _checked_vessel_pieces(outer, inner, volume, configs=((12, 2), (16, 2)), tolerance=0.05):
  """Vessel pieces for the first (sectors, segments) whose hulls hold volume within ``tolerance``.

  Falls back to the configuration closest to ``volume``. Wide, deep bowls need 16 sectors (33
  pieces) to keep their flat inner faces out of the cavity; most objects take the first (25).
  """
  best = None
  for sectors, segments in configs:
    pieces = vessel_pieces(outer, inner, sectors=sectors, max_segments=segments)
    err = abs(sum(hull_volume(p) for p in pieces) / volume - 1.0)
    if err <= tolerance:
      return pieces
    if best is None or err < best[0]:
      best = (err, pieces)
  return best[1]


def _c_handle(wall_radius, z_top: float, z_bottom: float, reach: float, tube_r: float, embed, side: float = 1.0,
              samples: int = 19, fullness: float = 0.6) -> np.ndarray:
  """(samples, 3) centre line of a C handle in the xz plane on the +x (side=1) or -x side.

  Leaves the wall horizontally at ``z_top``, reaches ``reach`` metres beyond the wall (to the
  tube's outer surface), returns at ``z_bottom``. ``wall_radius(z)`` and ``embed(z)`` give the body
  radius and how deep the ends sink in.
  """
  t = np.linspace(0.0, np.pi, samples)
  zc, b = 0.5 * (z_top + z_bottom), 0.5 * (z_top - z_bottom)
  z = zc + b * np.cos(t)
  x = wall_radius(z) - embed(z) * (1.0 - np.sin(t)) + (reach - tube_r) * np.sin(t) ** fullness
  return np.stack([side * x, np.zeros_like(x), z], -1)


def _wall_radius_fn(profile_rz: np.ndarray):
  """r(z) along the outer side of a profile whose z increases (first rising run of points)."""
  p = profile_rz[1:]
  run = np.flatnonzero(np.diff(p[:, 1]) < 0)
  p = p[: run[0] + 1] if len(run) else p
  return lambda z: np.interp(z, p[:, 1], p[:, 0])


def _slope_fn(profile_rz: np.ndarray):
  r = _wall_radius_fn(profile_rz)
  return lambda z: np.abs(r(z + 1e-3) - r(z - 1e-3)) / 2e-3


# ---------------------------------------------------------------- open vessels


def _cup_wall(rng, height, rim_r, wall, base_ratio, rows=24):
  """Outer wall (rows, 2) from the base edge (r_b, 0) to the rim, with a little bulge."""
  r_b = rim_r * base_ratio
  bulge = _u(rng, 0.0, 0.003)  # >= 0: a concave outer wall would make its hull pieces overfill
  u = np.linspace(0.0, 1.0, rows)
  top = height - 0.5 * wall
  return np.stack([r_b + (rim_r - r_b) * u + bulge * np.sin(np.pi * u), top * u], -1), r_b, bulge


def cup(rng: np.random.Generator, name: str) -> ObjectAsset:
  """Cup: height 0.07-0.12 m, rim radius 0.030-0.045 m, wall 3-6 mm, tapering to the base."""
  height, rim_r, wall = _u(rng, 0.07, 0.12), _u(rng, 0.030, 0.045), _u(rng, 0.003, 0.006)
  base_t = wall + _u(rng, 0.002, 0.004)
  outer, r_b, bulge = _cup_wall(rng, height, rim_r, wall, _u(rng, 0.70, 0.92))
  inner = _inner_wall(outer, wall, base_t)
  parts = [revolve_profile(vessel_profile(outer, inner))]
  pieces = vessel_pieces(outer, inner, sectors=12, max_segments=1)
  return _asset(name, "cup", rng, parts, pieces,
                dict(height=height, rim_radius=rim_r, wall=wall, base_thickness=base_t, base_radius=r_b,
                     bulge=bulge))


def mug(rng: np.random.Generator, name: str) -> ObjectAsset:
  """Mug: a straighter cup body (cup ranges) plus a C handle (tube 4-7 mm, reach 25-40 mm)."""
  height, rim_r, wall = _u(rng, 0.07, 0.12), _u(rng, 0.030, 0.045), _u(rng, 0.003, 0.006)
  base_t = wall + _u(rng, 0.003, 0.005)
  outer, r_b, bulge = _cup_wall(rng, height, rim_r, wall, _u(rng, 0.86, 1.0))
  inner = _inner_wall(outer, wall, base_t)
  profile = vessel_profile(outer, inner)
  tube_r, reach = _u(rng, 0.004, 0.007), _u(rng, 0.025, 0.040)
  z_top = height * _u(rng, 0.72, 0.85)
  z_bottom = height * _u(rng, 0.15, 0.32)
  wall_r = lambda z: np.interp(z, outer[:, 1], outer[:, 0])
  path = _c_handle(wall_r, z_top, z_bottom, reach, tube_r, lambda z: 0.6 * wall + 0 * z,
                   fullness=_u(rng, 0.45, 0.8))
  parts = [revolve_profile(profile), sweep_tube(path, tube_r)]
  pieces = vessel_pieces(outer, inner, sectors=12, max_segments=1) + tube_pieces(path, tube_r, every=3)
  return _asset(name, "mug", rng, parts, pieces,
                dict(height=height, rim_radius=rim_r, wall=wall, base_thickness=base_t, base_radius=r_b,
                     bulge=bulge, handle_tube_radius=tube_r, handle_reach=reach, handle_z_top=z_top,
                     handle_z_bottom=z_bottom))


def bowl(rng: np.random.Generator, name: str) -> ObjectAsset:
  """Bowl: rim radius 0.06-0.11 m, height / diameter 0.3-0.5, wall 5-6.5% of the rim radius, flat foot.

  The wall grows with the bowl (3-7 mm), as ceramic bowls do; it also keeps the 2-segment collision
  wall within a few percent of the visual volume (a thin wall on a wide, deep curve would not be).
  """
  rim_r, ratio = _u(rng, 0.06, 0.11), _u(rng, 0.31, 0.48)
  wall = rim_r * _u(rng, 0.05, 0.065)
  height = ratio * 2.0 * rim_r - 0.5 * wall
  foot_r = rim_r * _u(rng, 0.4, 0.55)
  phi_max = np.radians(_u(rng, 65.0, 85.0))
  a, b = (rim_r - foot_r) / np.sin(phi_max), height / (1.0 - np.cos(phi_max))
  phi = np.linspace(0.0, phi_max, 28)
  outer = np.stack([foot_r + a * np.sin(phi), b * (1.0 - np.cos(phi))], -1)
  outer, inner = _fit_radius(outer, _inner_wall(outer, wall, wall), rim_r)
  parts = [revolve_profile(vessel_profile(outer, inner))]
  pieces = _checked_vessel_pieces(outer, inner, signed_volume(*parts[0]))
  return _asset(name, "bowl", rng, parts, pieces,
                dict(rim_radius=rim_r, height_over_diameter=ratio, wall=wall, foot_radius=foot_r,
                     flare_deg=float(np.degrees(phi_max))))


def plate(rng: np.random.Generator, name: str) -> ObjectAsset:
  """Plate: radius 0.08-0.14 m, height 0.015-0.03 m, flat well rising to a raised rim."""
  radius, total_h, wall = _u(rng, 0.08, 0.14), _u(rng, 0.017, 0.029), _u(rng, 0.004, 0.006)
  foot_r = radius * _u(rng, 0.45, 0.62)
  power = _u(rng, 1.6, 2.6)
  u = np.linspace(0.0, 1.0, 24)
  rim_r = radius - 0.5 * wall
  h = total_h - 0.8 * wall
  outer = np.stack([foot_r + (rim_r - foot_r) * u, h * u ** power], -1)
  outer, inner = _fit_radius(outer, _inner_wall(outer, wall, wall), radius)
  parts = [revolve_profile(vessel_profile(outer, inner))]
  pieces = vessel_pieces(outer, inner, sectors=12, max_segments=2)
  return _asset(name, "plate", rng, parts, pieces,
                dict(radius=radius, height=total_h, wall=wall, foot_radius=foot_r, rim_power=power))


# ---------------------------------------------------------------- closed bodies


def bottle(rng: np.random.Generator, name: str) -> ObjectAsset:
  """Bottle: height 0.15-0.30 m, body radius 0.025-0.045 m, neck radius 0.010-0.016 m, capped."""
  height, body_r, neck_r = _u(rng, 0.15, 0.30), _u(rng, 0.025, 0.045), _u(rng, 0.010, 0.016)
  neck_r = min(neck_r, 0.7 * body_r)
  style = ["cylinder", "tapered", "waisted", "round"][int(rng.integers(4))]
  cap_h, cap_extra = _u(rng, 0.012, 0.02), _u(rng, 0.001, 0.0025)
  shoulder_z = height * _u(rng, 0.50, 0.68)
  shoulder_len = height * _u(rng, 0.12, 0.22)
  neck_top = height - cap_h
  fillet = 0.004
  zb = np.linspace(fillet, shoulder_z, 16)
  ub = (zb - zb[0]) / (zb[-1] - zb[0])
  r_body = {"cylinder": body_r + 0 * ub, "tapered": body_r * (0.88 + 0.12 * ub),
            "waisted": body_r * (1.0 - 0.12 * np.sin(np.pi * ub)),
            "round": body_r * (0.9 + 0.1 * np.sin(np.pi * ub))}[style]
  phi = np.linspace(0, 0.5 * np.pi, 5)[:-1]
  base = np.stack([r_body[0] - fillet + fillet * np.sin(phi), fillet * (1 - np.cos(phi))], -1)
  us = np.linspace(0.0, 1.0, 12)[1:]
  zs = shoulder_z + shoulder_len * us
  rs = neck_r + (r_body[-1] - neck_r) * 0.5 * (1.0 + np.cos(np.pi * us))
  neck_z = np.linspace(zs[-1], neck_top, 4)[1:]
  cap_r = neck_r + cap_extra
  cap = np.array([[cap_r, neck_top], [cap_r, height - 0.0015], [cap_r - 0.0006, height - 0.0004],
                  [cap_r - 0.0015, height]])
  profile = np.concatenate([[[0.0, 0.0]], base, np.stack([r_body, zb], -1), np.stack([rs, zs], -1),
                            np.stack([np.full(3, neck_r), neck_z], -1), cap, [[0.0, height]]])
  parts = [revolve_profile(profile)]
  pieces = solid_pieces(profile, max_pieces=14)
  return _asset(name, "bottle", rng, parts, pieces,
                dict(height=height, body_radius=body_r, neck_radius=neck_r, style=style, cap_height=cap_h,
                     shoulder_z=shoulder_z, shoulder_length=shoulder_len))


def _pot_profile(rng, body_r, body_h, foot_r, open_r, lid_h, knob_r, knob_h, widest_frac):
  """Solid lathe profile of a lidded pot: foot, bulging body, lid seam, domed lid, knob."""
  z_max = body_h * widest_frac
  z1 = np.linspace(0.0, z_max, 12)[1:]
  r1 = foot_r + (body_r - foot_r) * np.sin(0.5 * np.pi * z1 / z_max) ** 0.8
  z2 = np.linspace(z_max, body_h, 12)[1:]
  r2 = open_r + (body_r - open_r) * np.cos(0.5 * np.pi * (z2 - z_max) / (body_h - z_max))
  seam = 0.0012  # the lid sits in a shallow groove, so the seam shows in renders
  lid_r = open_r + 0.001
  zl = body_h + 0.002 + lid_h * np.sin(0.5 * np.pi * np.linspace(0.0, 1.0, 8))
  neck_r = 0.55 * knob_r
  rl = neck_r + (lid_r - neck_r) * np.cos(0.5 * np.pi * np.linspace(0.0, 1.0, 8)) ** 0.7
  top = zl[-1]
  semi = 0.375 * knob_h
  zc = top + 0.25 * knob_h + semi
  phi = np.linspace(np.arcsin(neck_r / knob_r), np.pi, 9)[:-1]
  knob = np.concatenate([[[neck_r, top + 0.25 * knob_h]],
                         np.stack([knob_r * np.sin(phi), zc - semi * np.cos(phi)], -1)])
  return np.concatenate([[[0.0, 0.0], [foot_r, 0.0]], np.stack([r1, z1], -1), np.stack([r2, z2], -1),
                         [[open_r - seam, body_h], [open_r - seam, body_h + 0.002]],
                         np.stack([rl, zl], -1), knob, [[0.0, top + knob_h]]])


def teapot(rng: np.random.Generator, name: str) -> ObjectAsset:
  """Teapot: body radius 0.06-0.09 m, lid + knob, C handle on -x, tapering spout on +x."""
  body_r = _u(rng, 0.06, 0.09)
  body_h = body_r * _u(rng, 1.05, 1.45)
  foot_r, open_r = body_r * _u(rng, 0.6, 0.75), body_r * _u(rng, 0.45, 0.6)
  profile = _pot_profile(rng, body_r, body_h, foot_r, open_r, lid_h=body_r * _u(rng, 0.12, 0.22),
                         knob_r=_u(rng, 0.008, 0.013), knob_h=_u(rng, 0.012, 0.018),
                         widest_frac=_u(rng, 0.38, 0.5))
  wall_r, slope = _wall_radius_fn(profile), _slope_fn(profile)
  # Spout: leaves the body horizontally low on +x, sweeps up to a narrow tip near lid height.
  z0 = body_h * _u(rng, 0.28, 0.42)
  rs0, rs1 = _u(rng, 0.011, 0.016), _u(rng, 0.005, 0.008)
  tip_x = min(body_r + _u(rng, 0.045, 0.07), MAX_RADIUS - rs1 - 0.002)
  tip_z = body_h * _u(rng, 0.85, 1.02)
  x0 = wall_r(z0) - rs0 * (slope(z0) + 0.3) - 0.002
  s = np.linspace(0.0, 1.0, 13)[:, None]
  p0, p1, p2 = np.array([x0, 0, z0]), np.array([x0 + 0.6 * (tip_x - x0), 0, z0]), np.array([tip_x, 0, tip_z])
  spout = (1 - s) ** 2 * p0 + 2 * s * (1 - s) * p1 + s ** 2 * p2
  spout_r = rs0 + (rs1 - rs0) * s[:, 0] ** 0.8
  # Handle: C loop on -x from the shoulder down to below the widest part.
  tube_r = _u(rng, 0.005, 0.008)
  reach = min(_u(rng, 0.03, 0.045), MAX_RADIUS - body_r)
  z_top, z_bottom = body_h * _u(rng, 0.72, 0.86), body_h * _u(rng, 0.18, 0.32)
  handle = _c_handle(wall_r, z_top, z_bottom, reach, tube_r,
                     lambda z: tube_r * (slope(z) + 0.3) + 0.0015, side=-1.0, fullness=_u(rng, 0.5, 0.8))
  parts = [revolve_profile(profile), sweep_tube(spout, spout_r), sweep_tube(handle, tube_r)]
  pieces = (solid_pieces(profile, max_pieces=12) + tube_pieces(spout, spout_r, every=3)
            + tube_pieces(handle, tube_r, every=3))
  return _asset(name, "teapot", rng, parts, pieces,
                dict(body_radius=body_r, body_height=body_h, foot_radius=foot_r, opening_radius=open_r,
                     spout_base_radius=rs0, spout_tip_radius=rs1, spout_tip_x=tip_x, spout_tip_z=tip_z,
                     handle_tube_radius=tube_r, handle_reach=reach))


def sugarbowl(rng: np.random.Generator, name: str) -> ObjectAsset:
  """Sugar bowl: body radius 0.04-0.06 m, lid + knob, optional pair of small ear handles."""
  body_r = _u(rng, 0.04, 0.06)
  body_h = body_r * _u(rng, 1.0, 1.4)
  foot_r, open_r = body_r * _u(rng, 0.6, 0.78), body_r * _u(rng, 0.7, 0.85)
  profile = _pot_profile(rng, body_r, body_h, foot_r, open_r, lid_h=body_r * _u(rng, 0.15, 0.3),
                         knob_r=_u(rng, 0.007, 0.011), knob_h=_u(rng, 0.010, 0.015),
                         widest_frac=_u(rng, 0.45, 0.6))
  parts = [revolve_profile(profile)]
  pieces = solid_pieces(profile, max_pieces=12)
  ears = bool(rng.uniform() < 0.65)
  params = dict(body_radius=body_r, body_height=body_h, foot_radius=foot_r, opening_radius=open_r, ears=ears)
  if ears:
    wall_r, slope = _wall_radius_fn(profile), _slope_fn(profile)
    tube_r, reach = _u(rng, 0.003, 0.0045), _u(rng, 0.012, 0.02)
    z_top = body_h * _u(rng, 0.7, 0.85)
    z_bottom = z_top - _u(rng, 0.015, 0.025)
    for side in (1.0, -1.0):
      path = _c_handle(wall_r, z_top, z_bottom, reach, tube_r, lambda z: tube_r * (slope(z) + 0.3) + 0.0015,
                       side=side, samples=13, fullness=0.7)
      parts.append(sweep_tube(path, tube_r))
      pieces += tube_pieces(path, tube_r, every=4)
    params.update(ear_tube_radius=tube_r, ear_reach=reach)
  return _asset(name, "sugarbowl", rng, parts, pieces, params)


GENERATORS = {"bottle": bottle, "bowl": bowl, "cup": cup, "plate": plate, "mug": mug,
              "sugarbowl": sugarbowl, "teapot": teapot}
assert tuple(GENERATORS) == CATEGORIES


def generate_object(category: str, seed, name: str | None = None) -> ObjectAsset:
  """One object of ``category`` from ``seed`` (int or numpy SeedSequence); same seed, same object."""
  if category not in GENERATORS:
    raise ValueError(f"unknown category {category!r}; choose one of {', '.join(CATEGORIES)}")
  rng = np.random.default_rng(seed)
  return GENERATORS[category](rng, name or f"{category}")
