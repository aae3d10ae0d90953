"""The report's charts, drawn with matplotlib's object API (no pyplot, no global backend): accuracy
by elevation with seed error bars, grouped category bars, training curves over seeds, and a forest
plot of paired differences. Each public function saves one PNG atomically and returns its path; the
``_*_figure`` helpers build the Figure alone, so that tests can read its axes.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path

from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.lines import Line2D

from dggn_jax.io import atomic_open

DPI = 110
WIDTH_IN = 7.3  # ~800 px at DPI
COLORS = ("#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2", "#7f7f7f")
SEEN_ELEVATIONS = (15.0, 45.0)  # the paper trains on these; every other elevation is novel
CHANCE_STYLE = dict(color="0.35", linestyle="--", linewidth=1.2)

Series = tuple[Sequence[float], Sequence[float], Sequence[float] | None]


def _num(v) -> float:
  """``v`` as a float, None as NaN (a missing cell draws nothing)."""
  return math.nan if v is None else float(v)


def _check_len(what: str, values, n: int, of: str) -> None:
  if values is not None and len(values) != n:
    raise ValueError(f"{what}: {len(values)} values for {n} {of}")


def _figure(height_in: float) -> Figure:
  fig = Figure(figsize=(WIDTH_IN, height_in), dpi=DPI, layout="constrained")
  FigureCanvasAgg(fig)
  return fig


def _save(fig: Figure, path: str | Path) -> Path:
  """Write ``fig`` as a PNG beside ``path`` and rename it into place (a killed writer leaves no half PNG)."""
  path = Path(path)
  with atomic_open(path, "wb") as fh:
    fig.savefig(fh, format="png", dpi=DPI)
  return path


def _legend_below(fig: Figure, ax) -> None:
  """The figure's legend under the axes, in up to three columns (the data stay unobstructed)."""
  handles, labels = ax.get_legend_handles_labels()
  if handles:
    fig.legend(handles, labels, loc="outside lower center", ncols=min(3, len(handles)), frameon=False)


# --------------------------------------------------------------------------------------------------
# Accuracy by elevation
# --------------------------------------------------------------------------------------------------


def _elevation_figure(series: dict[str, Series], *, title: str, ylabel: str = "accuracy (%)",
                      chance: float | None = 50.0, ylim: tuple[float, float] | None = None,
                      paper: dict[str, dict[float, float]] | None = None,
                      seen: Sequence[float] = SEEN_ELEVATIONS) -> Figure:
  """The Figure of ``elevation_chart`` (its one Axes is ``fig.axes[0]``)."""
  for name, (x, y, std) in series.items():
    _check_len(f"series {name!r}", y, len(x), "elevations")
    _check_len(f"series {name!r} (std)", std, len(x), "elevations")
  paper = paper or {}
  els = sorted({float(e) for x, _, _ in series.values() for e in x} |
               {float(e) for ref in paper.values() for e in ref})
  fig = _figure(4.4)
  ax = fig.add_subplot()
  step = min((b - a for a, b in zip(els, els[1:])), default=10.0)
  seen = {float(e) for e in seen}
  for e in els:  # novel elevations on a light band
    if e not in seen:
      ax.axvspan(e - 0.35 * step, e + 0.35 * step, color="0.93", zorder=0, linewidth=0)
  colour, lines, marks = {}, [], []
  for j, (name, (x, y, std)) in enumerate(series.items()):
    c = colour[name] = COLORS[j % len(COLORS)]
    xs, ys = [float(e) for e in x], [_num(v) for v in y]
    if std is None:
      lines += ax.plot(xs, ys, marker="o", color=c, linewidth=2, label=name)
    else:
      lines.append(ax.errorbar(xs, ys, yerr=[_num(s) for s in std], marker="o", color=c, linewidth=2,
                               capsize=5, capthick=1.5, elinewidth=1.5, label=name))
  for j, (name, ref) in enumerate(paper.items()):
    c = colour.get(name, COLORS[(len(series) + j) % len(COLORS)])
    pts = sorted((float(e), float(v)) for e, v in ref.items())
    marks += ax.plot([e for e, _ in pts], [v for _, v in pts], linestyle="none", marker="D", markersize=8,
                     markerfacecolor="none", markeredgecolor=c, markeredgewidth=1.6, label=f"paper: {name}")
  if chance is not None:
    marks.append(ax.axhline(chance, **CHANCE_STYLE, label=f"chance ({chance:g} %)"))
  ax.set_xticks(els, [f"{e:g}" for e in els])
  if ylim is not None:
    ax.set_ylim(*ylim)
  if els:
    ax.set_xlim(els[0] - 0.5 * step, els[-1] + 0.5 * step)
    top = ax.secondary_xaxis("top")
    top.set_xticks(els, ["seen" if e in seen else "novel" for e in els])
    top.tick_params(length=0, labelsize=9, labelcolor="0.35")
  ax.set_xlabel("camera elevation (deg)")
  ax.set_ylabel(ylabel)
  ax.set_title(title)
  ax.grid(axis="y", alpha=0.3)
  handles = lines + marks  # filled column by column: the series, then the paper's, then chance
  rows = max(1, min(3, len(lines)))
  note = "error bars: ±1 std over seeds" if any(std is not None for _, _, std in series.values()) else None
  fig.legend(handles, [h.get_label() for h in handles], loc="outside lower center",
             ncols=-(-len(handles) // rows), frameon=False, title=note, title_fontsize=8)
  return fig


def elevation_chart(series: dict[str, Series], path: str | Path, *, title: str,
                    ylabel: str = "accuracy (%)", chance: float | None = 50.0,
                    ylim: tuple[float, float] | None = None,
                    paper: dict[str, dict[float, float]] | None = None,
                    seen: Sequence[float] = SEEN_ELEVATIONS) -> Path:
  """One line per series {name: (elevations (deg), means, std over seeds or None)}, error bars
  where a std is given, x ticks at exactly the elevations given (novel ones shaded, ``seen`` ones
  labelled so above), a dashed chance line, and ``paper`` {name: {elevation: value}} as hollow
  diamonds (in the colour of the series of the same name). Returns ``path``."""
  return _save(_elevation_figure(series, title=title, ylabel=ylabel, chance=chance, ylim=ylim,
                                 paper=paper, seen=seen), path)


# --------------------------------------------------------------------------------------------------
# Category bars
# --------------------------------------------------------------------------------------------------


def _category_figure(categories: Sequence[str],
                     series: dict[str, tuple[Sequence[float | None], Sequence[float | None] | None]], *,
                     title: str, ylabel: str, chance: float | None = None,
                     ylim: tuple[float, float] | None = (0, 100),
                     counts: Sequence[int | None] | None = None) -> Figure:
  """The Figure of ``category_bars`` (its one Axes is ``fig.axes[0]``)."""
  n = len(categories)
  for name, (means, std) in series.items():
    _check_len(f"series {name!r}", means, n, "categories")
    _check_len(f"series {name!r} (std)", std, n, "categories")
  _check_len("counts", counts, n, "categories")
  fig = _figure(4.4)
  ax = fig.add_subplot()
  k = max(1, len(series))
  width = 0.8 / k
  lo = ylim[0] if ylim is not None else 0.0
  for j, (name, (means, std)) in enumerate(series.items()):
    c = COLORS[j % len(COLORS)]
    xs = [i - 0.4 + (j + 0.5) * width for i in range(n)]
    have = [i for i in range(n) if means[i] is not None and math.isfinite(means[i])]
    err = None
    if std is not None:
      err = [_num(std[i]) if std[i] is not None else 0.0 for i in have]
    ax.bar([xs[i] for i in have], [float(means[i]) for i in have], width * 0.92, color=c, label=name,
           yerr=err, capsize=3 if err is not None else 0, error_kw=dict(elinewidth=1.2, ecolor="0.15"))
    for i in set(range(n)) - set(have):
      ax.text(xs[i], lo, " no data", rotation=90, ha="center", va="bottom", fontsize=8, color="0.4")
  if chance is not None:
    ax.axhline(chance, **CHANCE_STYLE, label=f"chance ({chance:g} %)")
  labels = list(categories)
  if counts is not None:
    labels = [f"{c}\nn={m:,}" if m is not None else c for c, m in zip(categories, counts)]
  crowded = sum(len(str(c)) + 2 for c in categories) > 70
  ax.set_xticks(range(n), labels, rotation=30 if crowded else 0, ha="right" if crowded else "center")
  ax.set_xlim(-0.6, n - 0.4)
  if ylim is not None:
    ax.set_ylim(*ylim)
  ax.set_ylabel(ylabel)
  ax.set_title(title)
  ax.grid(axis="y", alpha=0.3)
  ax.set_axisbelow(True)
  _legend_below(fig, ax)
  return fig


def category_bars(categories: Sequence[str],
                  series: dict[str, tuple[Sequence[float | None], Sequence[float | None] | None]],
                  path: str | Path, *, title: str, ylabel: str, chance: float | None = None,
                  ylim: tuple[float, float] | None = (0, 100),
                  counts: Sequence[int | None] | None = None) -> Path:
  """Grouped bars, one group per category and one bar per series {name: (means, std or None)},
  with error bars from the std where given; a None mean draws no bar but "no data"; ``counts``
  puts "n=..." under each category label. Returns ``path``."""
  return _save(_category_figure(categories, series, title=title, ylabel=ylabel, chance=chance, ylim=ylim,
                                counts=counts), path)


# --------------------------------------------------------------------------------------------------
# Training curves
# --------------------------------------------------------------------------------------------------

Runs = Sequence[tuple[Sequence[int], Sequence[float]]]


def _training_figure(panels: Sequence[tuple[str, dict[str, Runs]]], *, ylabel: str = "loss",
                     logy: bool = False) -> Figure:
  """The Figure of ``training_curves`` (one Axes per panel, in order)."""
  for title, series in panels:
    for name, runs in series.items():
      for r, (steps, values) in enumerate(runs):
        _check_len(f"panel {title!r}, series {name!r}, run {r}", values, len(steps), "steps")
  fig = _figure(0.6 + 2.5 * max(1, len(panels)))
  axes = fig.subplots(max(1, len(panels)), 1, squeeze=False)[:, 0]
  for ax, (title, series) in zip(axes, panels):
    drawn = False
    for j, (name, runs) in enumerate(series.items()):
      c = COLORS[j % len(COLORS)]
      runs = [(s, v) for s, v in runs if len(s)]
      for r, (steps, values) in enumerate(runs):
        few = len(steps) <= 30
        label = (name if len(runs) == 1 else f"{name} ({len(runs)} seeds)") if r == 0 else "_nolegend_"
        ax.plot([int(s) for s in steps], [_num(v) for v in values], color=c, alpha=0.85,
                linewidth=1.0 if len(runs) > 1 else 1.5, marker="o" if few else None, markersize=3,
                label=label)
        drawn = True
    if not drawn:
      ax.text(0.5, 0.5, "no data", transform=ax.transAxes, ha="center", va="center", color="0.4")
    if logy and drawn:
      ax.set_yscale("log")
    ax.set_title(title)
    ax.set_ylabel(ylabel)
    ax.grid(alpha=0.3)
    if drawn:
      ax.legend(loc="upper right", fontsize=9, framealpha=0.85)
  axes[-1].set_xlabel("step")
  return fig


def training_curves(panels: Sequence[tuple[str, dict[str, Runs]]], path: str | Path, *,
                    ylabel: str = "loss", logy: bool = False) -> Path:
  """One subplot per panel (title, {series name: [(steps, values) per training seed]}): the runs
  of a series share its colour, thin where there are several, with one legend entry per series.
  Returns ``path``."""
  return _save(_training_figure(panels, ylabel=ylabel, logy=logy), path)


# --------------------------------------------------------------------------------------------------
# Paired differences
# --------------------------------------------------------------------------------------------------


def _interval_figure(rows: dict[str, tuple[float, float, float]], *, title: str, xlabel: str) -> Figure:
  """The Figure of ``interval_chart`` (its one Axes is ``fig.axes[0]``)."""
  for label, (mean, low, high) in rows.items():
    if not low <= mean <= high:
      raise ValueError(f"row {label!r}: the interval [{low}, {high}] does not hold its mean {mean}")
  labels = list(rows)
  fig = _figure(1.5 + 0.45 * max(1, len(rows)))
  ax = fig.add_subplot()
  ys = list(range(len(rows)))[::-1]  # the first row on top
  for y, (mean, low, high) in zip(ys, rows.values()):
    clear = low > 0 or high < 0  # the interval excludes zero: filled marker
    ax.errorbar([mean], [y], xerr=[[mean - low], [high - mean]], fmt="o", color=COLORS[0], capsize=5,
                elinewidth=2, markersize=7, markerfacecolor=COLORS[0] if clear else "white",
                markeredgewidth=1.6)
  ax.axvline(0.0, **CHANCE_STYLE)
  ax.set_yticks(ys, labels)
  ax.set_ylim(-0.7, len(rows) - 0.3)
  right = ax.secondary_yaxis("right")
  right.set_yticks(ys, [f"{m:+.2f} [{lo:+.2f}, {hi:+.2f}]" for m, lo, hi in rows.values()])
  right.tick_params(length=0, labelsize=9)
  lo = min([0.0] + [r[1] for r in rows.values()])
  hi = max([0.0] + [r[2] for r in rows.values()])
  pad = 0.08 * (hi - lo or 1.0)
  ax.set_xlim(lo - pad, hi + pad)
  ax.set_xlabel(xlabel)
  ax.set_title(title)
  ax.grid(axis="x", alpha=0.3)
  handles = [Line2D([], [], marker="o", color=COLORS[0], linestyle="none", label="95 % interval excludes 0"),
             Line2D([], [], marker="o", color=COLORS[0], markerfacecolor="white", linestyle="none",
                    label="includes 0")]
  fig.legend(handles=handles, loc="outside lower center", ncols=2, frameon=False, fontsize=9)
  return fig


def interval_chart(rows: dict[str, tuple[float, float, float]], path: str | Path, *, title: str,
                   xlabel: str) -> Path:
  """A forest plot: per row label a mean with its 95 % interval (mean, low, high), a vertical zero
  line, and the numbers on the right; filled markers where the interval excludes zero. Returns
  ``path``."""
  return _save(_interval_figure(rows, title=title, xlabel=xlabel), path)
