"""The report's matplotlib charts: each writes a readable PNG, atomically; the elevation axis ticks
at exactly the elevations given; std draws error bars; missing bars say "no data"; bad input names
the series at fault."""

from __future__ import annotations

import pytest
from matplotlib.container import ErrorbarContainer
from PIL import Image

from dggn_jax import charts

ELS = [15.0, 30.0, 45.0, 60.0]
PAPER = {"DGGN": {15: 76.55, 30: 75.27, 45: 77.25, 60: 75.76}}


def _png_ok(path, min_w=700, max_w=1000):
  with Image.open(path) as im:
    assert im.format == "PNG"
    w, h = im.size
  assert min_w <= w <= max_w and 250 <= h <= 1200, (w, h)
  assert not [p for p in path.parent.iterdir() if p.name.startswith(".")], "temporary file left behind"


def _errorbars(ax) -> int:
  return sum(isinstance(c, ErrorbarContainer) for c in ax.containers)


def _legend_texts(fig) -> list[str]:
  return [t.get_text() for leg in fig.legends + [a.get_legend() for a in fig.axes if a.get_legend()]
          for t in leg.get_texts()]


def test_elevation_ticks_are_the_elevations():
  fig = charts._elevation_figure({"baseline CNN": (ELS, [70, 69, 71, 68], None),
                                  "DGGN": (ELS, [75, 74, 76, 74], [1.0, 1.2, 0.8, 1.5])},
                                 title="t", paper=PAPER)
  ax = fig.axes[0]
  assert list(ax.get_xticks()) == ELS
  assert [t.get_text() for t in ax.get_xticklabels()] == ["15", "30", "45", "60"]
  assert _errorbars(ax) == 1  # DGGN has a std, the baseline none
  assert {"baseline CNN", "DGGN", "paper: DGGN", "chance (50 %)"} <= set(_legend_texts(fig))
  lo, hi = ax.get_ylim()
  assert lo <= 50 <= hi  # the chance line is in view


def test_elevation_seen_and_novel_marked():
  fig = charts._elevation_figure({"DGGN": (ELS, [75, 74, 76, 74], None)}, title="t", chance=None)
  ax = fig.axes[0]
  top = [c for c in ax.child_axes][0]
  assert [t.get_text() for t in top.get_xticklabels()] == ["seen", "novel", "seen", "novel"]
  assert _errorbars(ax) == 0


def test_elevation_chart_writes_png(tmp_path):
  p = charts.elevation_chart({"DGGN": (ELS, [75, 74, 76, 74], [1, 1, 1, 1])}, tmp_path / "e.png",
                             title="accuracy", ylim=(40, 90), paper=PAPER)
  assert p == tmp_path / "e.png"
  _png_ok(p)
  p.write_bytes(b"old")  # a rerun replaces the file
  charts.elevation_chart({"DGGN": (ELS, [75, 74, 76, 74], None)}, p, title="accuracy")
  _png_ok(p)


@pytest.mark.parametrize("series", [{"DGGN": (ELS, [75, 74, 76], None)},
                                    {"DGGN": (ELS, [75, 74, 76, 74], [1.0, 2.0])}])
def test_elevation_mismatched_lengths(series, tmp_path):
  with pytest.raises(ValueError, match="'DGGN'"):
    charts.elevation_chart(series, tmp_path / "e.png", title="t")
  assert not (tmp_path / "e.png").exists()


CATS = ["bottle", "bowl", "mug", "all"]


def test_category_bars_no_data_and_counts():
  fig = charts._category_figure(CATS, {"baseline CNN": ([70, None, 65, 68], None),
                                       "DGGN": ([75, 77, None, 76], [1, 2, None, 1])},
                                title="t", ylabel="accuracy (%)", chance=50.0, counts=[2000, 1500, 0, 3500])
  ax = fig.axes[0]
  texts = [t.get_text().strip() for t in ax.texts]
  assert texts.count("no data") == 2
  labels = [t.get_text() for t in ax.get_xticklabels()]
  assert labels[0] == "bottle\nn=2,000" and labels[3] == "all\nn=3,500"
  assert _errorbars(ax) == 1
  assert sum(len(c.patches) for c in ax.containers if hasattr(c, "patches")) == 6  # 8 slots, 2 empty
  assert ax.get_ylim() == (0, 100)


def test_category_bars_writes_png(tmp_path):
  p = charts.category_bars(CATS, {"DGGN": ([75, 77, 70, 76], [1, 2, 1, 1])}, tmp_path / "c.png",
                           title="t", ylabel="success (%)")
  _png_ok(p)


def test_category_bars_mismatched_lengths(tmp_path):
  with pytest.raises(ValueError, match="'baseline CNN'"):
    charts.category_bars(CATS, {"baseline CNN": ([70, 71], None)}, tmp_path / "c.png", title="t", ylabel="y")
  with pytest.raises(ValueError, match="counts"):
    charts.category_bars(CATS, {"DGGN": ([1, 2, 3, 4], None)}, tmp_path / "c.png", title="t", ylabel="y",
                         counts=[1, 2])


def _runs(k, scale=1.0):
  return [(list(range(100, 1100, 100)), [scale * (1 + s) / (i + 1) for i in range(10)]) for s in range(k)]


def test_training_curves_share_colour_per_series(tmp_path):
  panels = [("shape network loss", {"train": _runs(3), "val": _runs(3, 1.2)}),
            ("outcome loss (DGGN)", {"train": _runs(1)})]
  fig = charts._training_figure(panels)
  assert len(fig.axes) == 2
  ax = fig.axes[0]
  assert len(ax.lines) == 6
  assert len({ln.get_color() for ln in ax.lines[:3]}) == 1 and ax.lines[0].get_color() != ax.lines[3].get_color()
  assert [t.get_text() for t in ax.get_legend().get_texts()] == ["train (3 seeds)", "val (3 seeds)"]
  assert [t.get_text() for t in fig.axes[1].get_legend().get_texts()] == ["train"]
  p = charts.training_curves(panels, tmp_path / "t.png")
  _png_ok(p)


def test_training_curves_mismatched_lengths(tmp_path):
  with pytest.raises(ValueError, match="'val'"):
    charts.training_curves([("p", {"val": [([1, 2, 3], [0.5, 0.4])]})], tmp_path / "t.png")


def test_interval_chart(tmp_path):
  rows = {"15 deg": (4.2, 2.1, 6.3), "30 deg": (1.0, -1.5, 3.5), "all": (2.0, 0.8, 3.2)}
  fig = charts._interval_figure(rows, title="DGGN minus baseline", xlabel="points")
  ax = fig.axes[0]
  assert [t.get_text() for t in ax.get_yticklabels()] == list(rows)
  assert _errorbars(ax) == 3
  assert any(list(ln.get_xdata()) == [0.0, 0.0] for ln in ax.lines)  # the zero line
  lo, hi = ax.get_xlim()
  assert lo < -1.5 and hi > 6.3
  _png_ok(charts.interval_chart(rows, tmp_path / "i.png", title="t", xlabel="points"))
  with pytest.raises(ValueError, match="'30 deg'"):
    charts.interval_chart({"30 deg": (5.0, -1.5, 3.5)}, tmp_path / "i.png", title="t", xlabel="x")
