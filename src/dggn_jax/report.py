"""The report of a pipeline run: markdown tables in the layout of the paper's Tables I-III, the
per-stage time table, and PNG figures (inputs and reconstructions, local gripper views, planning
trajectories, accuracy / success charts, training curves). Everything is read from the workdir.
"""

from __future__ import annotations

import json
import math
import time
from pathlib import Path

import jax
import numpy as np

from dggn_jax import diagnostics, evaluate, headline, layout
from dggn_jax.data.shards import iter_shards
from dggn_jax.io import atomic_open, atomic_write_json, read_json
from dggn_jax.objects.asset import CATEGORIES, category_order
from dggn_jax.report_figures import (run_metrics, figure_accuracy, figure_categories, figure_local_views,
                                     figure_paired, figure_planning, figure_planning_bars, figure_shapes,
                                     figure_training, table_row)
from dggn_jax.pipeline import RECORD_KEYS, STAGES
from dggn_jax.versions import host_line, versions_line

NAMES = diagnostics.NAMES
MIN_SEARCHES_FOR_RELATIVE = 100  # fewer searches: a relative improvement is noise, not printed


def _fmt(v, digits: int = 2) -> str:
  return "–" if v is None else f"{v:.{digits}f}"


def outcome_markdown(outcome: dict, elevations, caption: str, spread: dict | None = None) -> str:
  """Rows 'baseline CNN (el)' / 'DGGN (el)' [/ the oracle's] per elevation, each cell the mean
  over training seeds with ``spread``'s standard deviation; the better of baseline and DGGN in
  bold."""
  models = [m for m in ("baseline", "dggn", "oracle") if m in outcome]
  cols = category_order(k for m in models for e in elevations for k in table_row(outcome[m], e)) + ["all"]
  lines = [f"**{caption}**", "", "| method / category | " + " | ".join(cols) + " |",
           "| --- |" + " ---: |" * len(cols)]
  for el in elevations:
    rows = {m: table_row(outcome[m], el) for m in models}
    sds = {m: table_row((spread or {}).get(m, {}), el) for m in models}
    for m in models:
      other = rows["dggn" if m == "baseline" else "baseline"]
      cells = []
      for c in cols:
        v, sd = rows[m].get(c), sds[m].get(c)
        text = _fmt(v) + (f" ± {sd:.2f}" if sd is not None and v is not None else "")
        bold = m != "oracle" and v is not None and other.get(c) is not None and v > other[c]
        cells.append(f"**{text}**" if bold else text)
      lines.append(f"| {NAMES[m]} ({el:g}) | " + " | ".join(cells) + " |")
  lines.append("| random guess | " + " | ".join("50.00" for _ in cols) + " |")
  return "\n".join(lines) + "\n"


def paired_markdown(evaluation: dict, elevations) -> list[str]:
  """DGGN minus baseline per elevation, paired by training seed, with its 95 % t interval, and
  each network's ROC AUC (mean over seeds) beside it."""
  paired, auc = evaluation.get("paired", {}), evaluation.get("auc", {})
  seeds = evaluation.get("seeds", 1)
  models = [m for m in ("baseline", "dggn", "oracle") if m in auc]
  head = "| elevation | DGGN − baseline (points) | 95 % interval | per seed | " + \
      " | ".join(f"AUC {NAMES[m]}" for m in models) + " |"
  lines = [f"**DGGN minus baseline, paired by training seed ({seeds} seed{'s' if seeds != 1 else ''})**", "",
           head, "| --- | ---: | --- | --- |" + " ---: |" * len(models)]
  for el in elevations:
    p = paired.get(str(float(el)))
    if p is None:
      continue
    ci = f"[{p['low']:+.2f}, {p['high']:+.2f}]" if p.get("low") is not None else "– (one seed)"
    aucs = []
    for m in models:
      vals = [a.get(str(float(el)), a.get(float(el))) for a in auc[m]]
      vals = [v for v in vals if v is not None]
      aucs.append(f"{np.mean(vals):.3f}" if vals else "–")
    lines.append(f"| {el:g} | {p['mean']:+.2f} | {ci} | {', '.join(f'{d:+.1f}' for d in p['per_seed'])} | "
                 + " | ".join(aucs) + " |")
  lines.append("")
  if seeds < 2:
    lines += ["With one training seed there is no interval: two trainings of the same labels can differ by "
              "several points, so a single run cannot show a gap between the methods.", ""]
  return lines


def planning_markdown(tables: dict, searches_by_category: dict | None = None) -> str:
  """Per planner: success % per category (mean over training seeds ± their std), the searches
  behind each cell, and the Wilson 95 % interval of the pooled 'all' rate. The relative
  improvement is printed only over at least ``MIN_SEARCHES_FOR_RELATIVE`` searches."""
  out = []
  counts = searches_by_category or {}
  for planner, t in tables.items():
    cols = category_order(t["dggn"]) + ["all"]
    lines = [f"**Planning success (%) with {planner}, up to the recipe's max steps**", "",
             "| method / category | " + " | ".join(cols) + " | searches x seeds | 95 % interval (all) |",
             "| --- |" + " ---: |" * (len(cols) + 2)]
    for m in ("baseline", "dggn"):
      other = t["dggn" if m == "baseline" else "baseline"]
      sd = t[m].get("spread", {}).get("std", {})
      cells = []
      for c in cols:
        text = _fmt(t[m][c]) + (f" ± {sd[c]:.2f}" if sd.get(c) is not None else "")
        cells.append(f"**{text}**" if t[m][c] > other.get(c, 1e9) else text)
      spread = t[m].get("spread", {})
      seeds = spread.get("seeds", 1)
      lo_hi = spread.get("interval")
      ci = f"[{lo_hi[0]:.1f}, {lo_hi[1]:.1f}]" if lo_hi else "–"
      lines.append(f"| {NAMES[m]} + {planner} | " + " | ".join(cells) + f" | {t[m]['searches']} x {seeds} | {ci} |")
    if counts:
      lines.append("| searches per seed | " + " | ".join(str(counts.get(c, sum(counts.values()) if c == "all" else "–"))
                                                for c in cols) + " | | |")
    rel = t.get("relative_improvement", {})
    n_all = t["dggn"]["searches"]

    def rel_cell(c):
      n = n_all if c == "all" else counts.get(c, n_all if not counts else 0)
      return _fmt(rel.get(c)) if n >= MIN_SEARCHES_FOR_RELATIVE else "(n < 100)"

    lines.append("| rel. improvement (%) | " + " | ".join(rel_cell(c) for c in cols) + " | | |")
    out.append("\n".join(lines) + "\n")
  return "\n".join(out)


def _in_stage_order(stages: dict) -> list[str]:
  """The stage names of a ``stages.json`` record in pipeline order (unknown names last)."""
  return sorted(stages, key=lambda n: STAGES.index(n) if n in STAGES else len(STAGES))


def provenance_markdown(stages: dict, host: str, packages: str) -> list[str]:
  """Lines naming the stages that finished on another machine or under other packages than
  ``host`` / ``packages`` (the report's own ``versions.host_line()`` / ``versions_line()``;
  ``stages.json``'s ``host`` / ``packages``, absent in records older than them); none when all
  agree."""
  now = {"host": host, "packages": packages}
  lines = []
  for name in _in_stage_order(stages):
    rec = stages[name]
    if "finished" not in rec:
      continue
    where = [f"{prep} {rec[key]}" for key, prep in (("host", "on"), ("packages", "with"))
             if rec.get(key, now[key]) != now[key]]
    if where:
      lines.append(f"- `{name}` finished {' and '.join(where)}.")
  if not lines:
    return []
  return ["Stages that finished on another machine or with other packages than the above (a rerun "
          "here need not give their numbers):", "", *lines, ""]


def times_markdown(stages: dict) -> str:
  """The stage time table: the last call's wall time and how much of it JAX spent compiling
  (``compile_s``; absent in records older than it), and where a stage took several calls (a
  resumed run, or one cut by a time limit) the sum over all of them."""
  names = _in_stage_order(stages)
  multi = any(len(stages[n].get("calls", [])) > 1 for n in names)
  head = "| stage | wall time (s) | of it compiling (s) | finished |" if not multi else \
      "| stage | last call (s) | of it compiling (s) | all calls (s) | calls (interrupted) | finished |"
  lines = [head, "| --- | ---: | ---: | --- |" if not multi else "| --- | ---: | ---: | ---: | ---: | --- |"]
  total = total_all = total_compile = 0.0
  beside = []
  for name in names:
    rec = stages[name]
    last = rec.get("seconds")
    last_txt = "-" if last is None else f"{last:.1f}"
    compiling = rec.get("compile_s") if last is not None else None
    compile_txt = "-" if compiling is None else f"{compiling:.1f}"
    total_compile += compiling or 0.0
    shown = name
    if rec.get("beside"):
      shown = f"{name} (beside {', '.join(rec['beside'])})"
      beside.append(shown)
    if multi:
      calls = rec.get("calls", [])
      cut = sum(not c.get("completed", True) for c in calls)
      everything = rec.get("seconds_all_calls", last or 0.0)
      lines.append(f"| {shown} | {last_txt} | {compile_txt} | {everything:.1f} | {len(calls)} ({cut}) | "
                   f"{rec.get('finished', '')} |")
      total_all += everything
    else:
      lines.append(f"| {shown} | {last_txt} | {compile_txt} | {rec.get('finished', '')} |")
    total += last or 0.0
  lines.append(f"| **total** | **{total:.1f}** | **{total_compile:.1f}** | **{total_all:.1f}** | | |" if multi else
               f"| **total** | **{total:.1f}** | **{total_compile:.1f}** | |")
  note = (f"\n{'; '.join(beside)}: ran at the same time as those stages, so the total, which counts "
          "every stage, exceeds the wall time.\n") if beside else ""
  return "\n".join(lines) + "\n" + note


TRAIN_STAGES = (("train_shape", "shape network"), ("train_dggn", "DGGN outcome"),
                ("train_baseline", "baseline CNN outcome"), ("train_oracle", "oracle outcome (true voxels)"))


def training_markdown(stages: dict) -> list[str]:
  """Per training stage: the steps it reached (and whether a time budget cut it), its last
  validation pass, and which parameters the later stages used: that pass's, or with
  ``keep_best`` the best pass's."""
  rows = []
  for name, what in TRAIN_STAGES:
    rec = stages.get(name)
    if not rec or "step" not in rec:
      continue
    last = ", ".join(f"{k} {rec[k]:.3f}" for k in ("loss", "accuracy") if k in rec)
    best = rec.get("best")
    used = f"step {best['step']} (best {best['metric']} {best['value']:.3f})" if best else \
        f"step {rec['step']} (the last)"
    cut = " (time budget)" if rec.get("out_of_time") else ""
    rows.append(f"| {what} | {rec['step']}{cut} | {last} | {used} |")
    for k, r in enumerate(rec.get("seeds", [])[1:], start=1):
      best = r.get("best")
      used = f"step {best['step']} (best {best['metric']} {best['value']:.3f})" if best else f"step {r['step']} (the last)"
      last = ", ".join(f"{key} {r[key]:.3f}" for key in ("loss", "accuracy") if key in r)
      rows.append(f"| {what}, seed {k} | {r['step']}{' (time budget)' if r.get('out_of_time') else ''} | {last} | {used} |")
  if not rows:
    return []
  return ["## Training", "", "| network | steps | last validation pass | parameters used |",
          "| --- | ---: | --- | --- |", *rows, ""]


# --------------------------------------------------------------------------------------------------
# The report
# --------------------------------------------------------------------------------------------------


def _changes_markdown(recipe) -> list[str]:
  """The settings this run changed from its recipe file (``--set``), so that no reader takes a
  cut-down run for the recipe itself."""
  from dggn_jax.recipe import changes_from_source
  changes = changes_from_source(recipe)
  if changes is None:
    return [f"(The recipe file `{recipe.source}` could not be read to compare settings.)", ""]
  if not changes:
    return []
  rows = [f"| `{k}` | `{json.dumps(a, default=str)}` | `{json.dumps(b, default=str)}` |"
          for k, (a, b) in changes.items()]
  return [f"**Changed from the recipe file** ({len(changes)} settings, `--set`):", "",
          "| setting | recipe file | this run |", "| --- | --- | --- |", *rows, ""]


SIMULATORS = {"mujoco": "C MuJoCo", "mjx": "MJX", "warp": "MJX-Warp"}


def _simulator(planning: dict) -> str:
  """" (on C MuJoCo)" etc.: the backend planning.json records (older ones do not)."""
  b = planning.get("backend")
  return f" (on {SIMULATORS.get(b, b)})" if b else ""


def write_report(pipe) -> Path:
  """Write ``W/report/report.md``, its figures and ``W/report/headline.json``; returns the
  markdown path."""
  W = pipe.workdir
  stages = read_json(layout.stages_file(W)) if layout.stages_file(W).exists() else {}
  if not any("finished" in rec for name, rec in stages.items() if name != "report"):
    raise ValueError(f"nothing to report in {W}: no stage has finished there yet; run the pipeline "
                     f"first (`dggn reproduce --recipe R --workdir {W}`, or `dggn quickstart`)")
  out = layout.report_dir(W)
  out.mkdir(parents=True, exist_ok=True)
  recipe = pipe.recipe
  evaluation = read_json(layout.evaluation_file(W)) if layout.evaluation_file(W).exists() else None
  planning = read_json(layout.planning_file(W)) if layout.planning_file(W).exists() else None
  dev = jax.devices()[0]
  device = f"{dev.device_kind} ({dev.platform})"
  host, packages = host_line(), versions_line()
  md = [f"# dggn_jax report: recipe `{recipe.name}`", "",
        f"Written {time.strftime('%Y-%m-%d %H:%M')} from `{W}` on {device}. "
        f"Recipe: `{recipe.source}`.", "", f"Packages: {packages}.", "", f"Host: {host}.", ""]
  md += provenance_markdown(stages, host, packages)
  md += _changes_markdown(recipe)
  md += ["## Stages and their wall time", "", times_markdown(stages), ""]
  md += _data_section(stages, recipe)
  md += training_markdown(stages)
  figs = {}
  warnings = []
  if evaluation:
    out_t, spread = evaluation["outcome"], evaluation.get("outcome_std")
    els = [float(e) for e in recipe.evaluate.elevations]
    seen = [e for e in els if e in (15.0, 45.0)]
    novel = [e for e in els if e not in (15.0, 45.0)]
    n = sum(evaluation["eval_grasps"].values())
    seeds = evaluation.get("seeds", 1)
    md += ["## Grasp outcome prediction on novel objects (Tables I and II)", "",
           f"{n} balanced evaluation grasps of the test objects ({json.dumps(evaluation['eval_grasps'])}; "
           f"success rate {100 * evaluation['eval_success_rate']:.1f} %), each classified from "
           f"{recipe.evaluate.azimuths} azimuth(s) per elevation. Each cell is the mean over {seeds} training "
           f"seed{'s' if seeds != 1 else ''}{' ± their standard deviation' if seeds > 1 else ''}. Binomial "
           f"standard error of one seed's 'all' cell at 75 %: about {evaluate.se_points(n, 0.75):.1f} points.", ""]
    eval_labels = layout.labels_dir(W, balanced=True)
    if eval_labels.is_dir():
      test_ids = {sc.scene_id for sc in pipe.test_data()[0]}
      md += absent_categories_markdown((m for _, _, m in iter_shards(eval_labels) if m["scene_id"] in test_ids),
                                       evaluation["eval_grasps"])
    if seen:
      md += [outcome_markdown(out_t, seen, "Table I: accuracy (%) from seen elevations", spread), ""]
    if novel:
      md += [outcome_markdown(out_t, novel, "Table II: accuracy (%) from novel elevations", spread), ""]
    md += ["The paper (all categories): baseline CNN 71.42 / 71.32 (15 / 45 deg), 69.50 / 70.18 "
           "(30 / 60); DGGN 76.55 / 77.25, 75.27 / 75.76.", ""]
    if "oracle" in out_t:
      md += ["The oracle row is DGGN's outcome network trained and evaluated on the scenes' true 32³ voxels "
             "instead of the predicted grid: the ceiling of the geometry pathway.", ""]
    md += paired_markdown(evaluation, els)
    s = evaluation["shape"]
    md += ["## Shape generation (single view)", "",
           "| objects | voxel IoU | foreground depth L1 (mm) |", "| --- | ---: | ---: |"]
    for split in ("train", "test"):
      if split in s:
        md.append(f"| {split} | {s[split]['voxel_iou']:.3f} | {1000 * s[split]['depth_l1_m']:.1f} |")
    md.append("")
    by_cat = s.get("test", {}).get("by_category", {}).get("voxel_iou")
    if by_cat:
      md += ["Test IoU by category: " + ", ".join(f"{c} {v:.3f}" for c, v in by_cat.items()) + ".", ""]
    figs["accuracy"] = figure_accuracy(evaluation, out / "accuracy.png")
    figs["categories"] = figure_categories(evaluation, out / "accuracy_by_category.png")
    figs["paired"] = figure_paired(evaluation, out / "paired_difference.png")
    metrics = {f"{NAMES[m]} seed {k}": run_metrics(pipe.run_dir(m, "outcome", k))
               for m in recipe.outcome_models() for k in pipe.seeds("outcome")}
    warnings = diagnostics.diagnose(outcome=out_t, eval_grasps=evaluation["eval_grasps"], metrics=metrics,
                                    categories=_expected_categories(pipe))
  if planning:
    md += ["## Analysis-by-synthesis planning in simulation (Table III)", "",
           f"{planning['searches']} searches per method and training seed, each executed step by step in the "
           f"labelling trial{_simulator(planning)}. The paper: baseline CNN + CEM 55.85 %, DGGN + CEM 61.46 % "
           "(rel. improvement 10.03 %).", "",
           planning_markdown(planning["tables"], planning.get("searches_by_category")), ""]
    for k, p in enumerate(figure_planning_bars(planning, out / "planning_success.png")):
      figs[f"planning_bars{k}"] = p
  try:
    scenes, views, grasps = pipe.test_data()
    figs["shapes"] = figure_shapes(pipe, scenes, views, pipe.params("dggn", "shape"), out / "shapes.png",
                                   max_scenes=len(CATEGORIES))
    figs["local"] = figure_local_views(pipe, scenes, views, grasps, out / "local_views.png")
    if planning:
      figs["trajectories"] = figure_planning(pipe, scenes, views, out / "planning_trajectories.png")
  except FileNotFoundError as e:
    md += [f"(figures of the test scenes skipped: {e})", ""]
  figs["training"] = figure_training(pipe, out / "training.png")
  if warnings:
    md[md.index("## Stages and their wall time"):md.index("## Stages and their wall time")] = \
        ["## Warnings", "", *[f"- {w}" for w in warnings], ""]
  captions = {"accuracy": "Outcome accuracy by elevation (mean over seeds, ±1 std; hollow: the paper)",
              "categories": "Outcome accuracy by category",
              "paired": "DGGN minus baseline per elevation, paired by seed",
              "shapes": "Inputs and reconstructions (* voxels rendered from a novel 60 deg view)",
              "local": "DGGN's local 48x48 gripper views (predicted vs true grid), every category",
              "trajectories": "Planning trajectories (DGGN): blue start, red failed steps, green success",
              "training": "Training curves (every training seed)"}
  md += ["## Figures", ""]
  for k, p in figs.items():
    if p is not None:
      caption = captions.get(k, f"Planning success by category ({Path(p).stem})")
      md += [f"**{caption}**", "", f"![{k}]({Path(p).name})", ""]
  head = headline.build_headline(recipe=recipe, device=device, stages=stages, evaluation=evaluation,
                                 planning=planning, commit=headline.source_commit())
  headline.check_headline(head)
  atomic_write_json(layout.headline_file(W), head)
  path = layout.report_file(W)
  with atomic_open(path, "w") as fh:
    fh.write("\n".join(md) + "\n")
  return path


def _expected_categories(pipe) -> list[str]:
  """The categories of the run's test objects (each should have evaluation grasps)."""
  return category_order({sc.category for sc in pipe.test_data()[0]})


def absent_categories_markdown(metas, eval_grasps: dict) -> list[str]:
  """Why test-split categories have no balanced evaluation grasps (and so no column in Tables
  I-III), from the evaluation shards' metadata ``metas``: no seed grasp found, or every seed
  given up before it had its balanced set (at the draw limit, or once it could not reach it)."""
  stats: dict[str, dict] = {}
  for meta in metas:
    cat = meta["object"]["category"]
    if eval_grasps.get(cat, 0):
      continue
    s = stats.setdefault(cat, {"scenes": 0, "seeds": 0, "drawn": 0, "per_seed": meta["job"]["per_seed"]})
    s["scenes"] += 1
    s["seeds"] += int(meta["counts"]["seeds_found"])
    s["drawn"] += int(meta["counts"]["drawn"])
  if not stats:
    return []
  parts = []
  for cat in category_order(stats):
    s = stats[cat]
    scenes = f"{s['scenes']} test scene{'s' if s['scenes'] != 1 else ''}"
    if s["seeds"] == 0:
      parts.append(f"**{cat}**: the seed sampler found no verified seed grasp on its {scenes}")
    else:
      half = s["per_seed"] // 2
      parts.append(f"**{cat}**: none of its {s['seeds']} seed grasps on {scenes} got a balanced set of "
                   f"{half} successes and {half} failures ({s['drawn']:,} perturbed grasps simulated)")
  return ["Not in the tables (no balanced evaluation grasps, so no accuracy and no planning searches): "
          + "; ".join(parts) + ".", ""]


def _data_section(stages: dict, recipe=None) -> list[str]:
  """The perturbation law of each split (with ``recipe``), and each data stage's own counts (per
  category for the label stages); its times and host are in the header and the stage table."""
  lines = ["## Data", ""]
  if recipe is not None:
    laws = recipe.perturbation_laws()
    law_text = "; ".join(f"{k} {v[0] * 100:g} cm / {math.degrees(v[1]):.0f} deg" for k, v in laws.items())
    one = len({tuple(v) for v in laws.values()}) == 1
    lines += [f"Seed perturbation law (position std per axis / rotation std per Euler angle): {law_text}"
              + (" (one law for all splits)." if one else " (**the splits differ**: [perturbation] mixed = true)."), ""]
  for name, what in (("objects", "objects"), ("render", "renders"), ("label", "training grasps"),
                     ("eval_label", "validation and test grasps (balanced)")):
    rec = stages.get(name)
    if rec:
      info = {k: v for k, v in rec.items() if k not in RECORD_KEYS and k not in ("by_category", "mjx", "law")}
      lines.append(f"* {what}: " + ", ".join(f"{k} {_fmt(v, 3) if isinstance(v, float) else v}"
                                             for k, v in info.items()))
  for name, what in (("label", "Training grasps"), ("eval_label", "Validation and test grasps")):
    cats = stages.get(name, {}).get("by_category")
    if cats:
      lines += ["", f"{what} by category:", "", "| category | scenes | seeds | grasps | successes |",
                "| --- | ---: | ---: | ---: | ---: |"]
      lines += [f"| {c} | {r['scenes']} | {r['seeds']} | {r['grasps']:,} | {r['successes']:,} |"
                for c, r in sorted(cats.items(), key=lambda kv: category_order(cats).index(kv[0]))]
  return lines + [""]
