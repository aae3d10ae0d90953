"""Small image helpers for figures: depth and mask colouring and labelled PNG grids (PIL only)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from PIL import Image, ImageDraw

# A perceptually ordered colour ramp (viridis, 9 anchors), so depth figures need no matplotlib.
_VIRIDIS = np.array([[68, 1, 84], [71, 44, 122], [59, 81, 139], [44, 113, 142], [33, 144, 141],
                     [39, 173, 129], [92, 200, 99], [170, 220, 50], [253, 231, 37]], np.float64)


def colormap(x: np.ndarray) -> np.ndarray:
  """uint8 RGB (..., 3) of values x (...) in [0, 1] on the viridis ramp."""
  x = np.clip(np.nan_to_num(np.asarray(x, np.float64)), 0.0, 1.0) * (len(_VIRIDIS) - 1)
  i = np.minimum(np.floor(x).astype(int), len(_VIRIDIS) - 2)
  f = (x - i)[..., None]
  return ((1 - f) * _VIRIDIS[i] + f * _VIRIDIS[i + 1]).astype(np.uint8)


def depth_to_rgb(depth: np.ndarray, near: float, far: float, background=(255, 255, 255)) -> np.ndarray:
  """Colour a depth map (H, W): near is bright, far dark; pixels at Z_far get ``background``."""
  depth = np.asarray(depth, np.float64)
  empty = depth >= far - 1e-6
  lo = depth[~empty].min() if (~empty).any() else near
  hi = depth[~empty].max() if (~empty).any() else far
  rgb = colormap(1.0 - (depth - lo) / max(hi - lo, 1e-6))
  rgb[empty] = background
  return rgb


def mask_to_rgb(mask: np.ndarray) -> np.ndarray:
  """Grey-scale uint8 RGB (H, W, 3) of a silhouette in [0, 1]."""
  m = (np.clip(np.asarray(mask, np.float64), 0, 1) * 255).astype(np.uint8)
  return np.repeat(m[..., None], 3, axis=-1)


def image_grid(rows: list[list[np.ndarray]], row_labels=None, col_labels=None, scale: int = 2,
               pad: int = 4) -> Image.Image:
  """A PIL image of uint8 RGB tiles (each (h, w, 3)) laid out in rows, upscaled by ``scale``."""
  th = max(t.shape[0] for r in rows for t in r) * scale
  tw = max(t.shape[1] for r in rows for t in r) * scale
  left = 90 if row_labels else 0
  top = 16 if col_labels else 0
  ncol = max(len(r) for r in rows)
  img = Image.new("RGB", (left + ncol * (tw + pad) + pad, top + len(rows) * (th + pad) + pad), "white")
  draw = ImageDraw.Draw(img)
  for c, label in enumerate(col_labels or []):
    draw.text((left + pad + c * (tw + pad), 2), str(label), fill="black")
  for r, row in enumerate(rows):
    y = top + pad + r * (th + pad)
    if row_labels:
      draw.text((4, y + th // 2 - 6), str(row_labels[r]), fill="black")
    for c, tile in enumerate(row):
      t = Image.fromarray(np.asarray(tile, np.uint8)).resize((tile.shape[1] * scale, tile.shape[0] * scale),
                                                             Image.NEAREST)
      img.paste(t, (left + pad + c * (tw + pad), y))
  return img


def save_png(img: Image.Image, path: str | Path) -> Path:
  """Save atomically (a killed writer leaves no half PNG)."""
  from dggn_jax.io import atomic_open
  with atomic_open(path, "wb") as fh:
    img.save(fh, format="PNG")
  return Path(path)


# --------------------------------------------------------------------------------------------------
# Charts (PIL only): what the report draws instead of tables where a picture reads faster
# --------------------------------------------------------------------------------------------------

PALETTE = [(31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40), (148, 103, 189),
           (140, 86, 75), (227, 119, 194), (127, 127, 127)]


def _nice_range(lo: float, hi: float) -> tuple[float, float]:
  if not np.isfinite(lo) or not np.isfinite(hi):
    return 0.0, 1.0
  if hi - lo < 1e-12:
    return lo - 0.5, hi + 0.5
  pad = 0.05 * (hi - lo)
  return lo - pad, hi + pad


def _axes(draw, box, xr, yr, title, xlabel, ylabel, yticks=5):
  x0, y0, x1, y1 = box
  draw.rectangle(box, outline="black")
  draw.text((x0, 6), title, fill="black")
  draw.text(((x0 + x1) // 2 - 3 * len(xlabel), y1 + 20), xlabel, fill="black")
  draw.text((4, y0 - 14), ylabel, fill="black")
  for i in range(yticks + 1):
    v = yr[0] + (yr[1] - yr[0]) * i / yticks
    y = y1 - (y1 - y0) * i / yticks
    draw.line([(x0 - 3, y), (x0, y)], fill="black")
    draw.line([(x0 + 1, y), (x1 - 1, y)], fill=(230, 230, 230))
    draw.text((4, y - 6), f"{v:.3g}", fill="black")


def line_chart(series: dict[str, tuple], title: str = "", xlabel: str = "", ylabel: str = "",
               size=(560, 320), logy: bool = False) -> Image.Image:
  """Lines of ``series`` {name: (x (N,), y (N,))} with axes, ticks and a legend."""
  img = Image.new("RGB", size, "white")
  draw = ImageDraw.Draw(img)
  box = (60, 28, size[0] - 130, size[1] - 36)
  pts = {k: (np.asarray(x, np.float64), np.asarray(y, np.float64)) for k, (x, y) in series.items() if len(x)}
  tf = (lambda y: np.log10(np.maximum(y, 1e-12))) if logy else (lambda y: y)
  allx = np.concatenate([x for x, _ in pts.values()]) if pts else np.zeros(1)
  ally = np.concatenate([tf(y) for _, y in pts.values()]) if pts else np.zeros(1)
  ok = np.isfinite(ally)
  xr = _nice_range(float(allx.min()), float(allx.max()))
  yr = _nice_range(float(ally[ok].min()) if ok.any() else 0.0, float(ally[ok].max()) if ok.any() else 1.0)
  _axes(draw, box, xr, yr, title, xlabel, ("log10 " if logy else "") + ylabel)
  for i in range(5):
    v = xr[0] + (xr[1] - xr[0]) * i / 4
    x = box[0] + (box[2] - box[0]) * i / 4
    draw.text((x - 10, box[3] + 4), f"{v:.3g}", fill="black")
  for j, (name, (x, y)) in enumerate(pts.items()):
    c = PALETTE[j % len(PALETTE)]
    px = box[0] + (x - xr[0]) / (xr[1] - xr[0]) * (box[2] - box[0])
    py = box[3] - (tf(y) - yr[0]) / (yr[1] - yr[0]) * (box[3] - box[1])
    keep = np.isfinite(py)
    draw.line(list(zip(px[keep], py[keep])), fill=c, width=2)
    if keep.sum() <= 12:
      for u, v in zip(px[keep], py[keep]):
        draw.ellipse([u - 3, v - 3, u + 3, v + 3], fill=c)
    draw.line([(box[2] + 8, box[1] + 8 + 16 * j), (box[2] + 24, box[1] + 8 + 16 * j)], fill=c, width=3)
    draw.text((box[2] + 28, box[1] + 2 + 16 * j), name[:16], fill="black")
  return img


def bar_chart(groups: list[str], series: dict[str, list[float]], title: str = "", ylabel: str = "",
              size=(640, 320), floor: float | None = None, ylim=None) -> Image.Image:
  """Grouped bars: one group per entry of ``groups``, one bar per series; optional dashed floor."""
  img = Image.new("RGB", size, "white")
  draw = ImageDraw.Draw(img)
  box = (60, 28, size[0] - 130, size[1] - 36)
  vals = np.array([[np.nan if v is None else v for v in vs] for vs in series.values()], np.float64)
  if ylim is None:
    hi = np.nanmax(vals) if np.isfinite(vals).any() else 1.0
    ylim = (0.0, max(hi, floor or 0.0) * 1.1 or 1.0)
  _axes(draw, box, (0, 1), ylim, title, "", ylabel)
  n, k = len(groups), max(1, len(series))
  gw = (box[2] - box[0]) / max(n, 1)
  bw = 0.8 * gw / k
  for g, name in enumerate(groups):
    draw.text((box[0] + g * gw + 2, box[3] + 4), name[:max(4, int(gw // 6))], fill="black")  # ~6 px a char
  for j, (label, vs) in enumerate(series.items()):
    c = PALETTE[j % len(PALETTE)]
    for g, v in enumerate(vs):
      if v is None or not np.isfinite(v):
        continue
      x = box[0] + g * gw + 0.1 * gw + j * bw
      y = box[3] - (v - ylim[0]) / (ylim[1] - ylim[0]) * (box[3] - box[1])
      draw.rectangle([x, min(y, box[3]), x + bw - 1, box[3]], fill=c)
    draw.rectangle([box[2] + 8, box[1] + 4 + 16 * j, box[2] + 20, box[1] + 14 + 16 * j], fill=c)
    draw.text((box[2] + 26, box[1] + 2 + 16 * j), label[:16], fill="black")
  if floor is not None:
    y = box[3] - (floor - ylim[0]) / (ylim[1] - ylim[0]) * (box[3] - box[1])
    for x in range(box[0], box[2], 8):
      draw.line([(x, y), (x + 4, y)], fill="black")
    draw.text((box[2] + 8, y - 6), f"floor {floor:g}", fill="black")
  return img


def project_points(view: np.ndarray, projection: np.ndarray, points: np.ndarray, height: int,
                   width: int) -> np.ndarray:
  """Pixel (column, row) coordinates (N, 2) of world points (N, 3) in an OpenGL camera."""
  p = np.concatenate([np.asarray(points, np.float64), np.ones((len(points), 1))], 1)
  clip = p @ (np.asarray(projection, np.float64) @ np.asarray(view, np.float64)).T
  ndc = clip[:, :3] / clip[:, 3:4]
  return np.stack([(ndc[:, 0] + 1) * 0.5 * width, (1 - ndc[:, 1]) * 0.5 * height], 1)


def draw_trajectory(rgb: np.ndarray, pixels: np.ndarray, outcomes: np.ndarray, scale: int = 3) -> np.ndarray:
  """The image (H, W, 3) upscaled with a path through ``pixels`` (T, 2): red failed, green success."""
  img = Image.fromarray(np.asarray(rgb, np.uint8)).resize((rgb.shape[1] * scale, rgb.shape[0] * scale),
                                                          Image.NEAREST)
  draw = ImageDraw.Draw(img)
  pts = [(float(u) * scale, float(v) * scale) for u, v in pixels]
  if len(pts) > 1:
    draw.line(pts, fill=(255, 255, 0), width=1)
  for t, ((u, v), ok) in enumerate(zip(pts, outcomes)):
    r = 4 if (ok or t == 0) else 2
    c = (0, 200, 0) if ok else ((60, 60, 255) if t == 0 else (230, 30, 30))
    draw.ellipse([u - r, v - r, u + r, v + r], outline=c, width=2)
  return np.asarray(img)
