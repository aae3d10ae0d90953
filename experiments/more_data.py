"""Do more training grasps, steps, objects, pixels or channels raise the outcome networks' accuracy?

The quickstart trains both outcome networks for a few hundred steps on a few thousand labelled
grasps, and scores 53-59 % on its balanced test sets (the paper: 70-77 %). Its labels are smooth
enough to allow much more (``experiments/label_smoothness.py``). Which is short, data or training?
This takes a finished workdir (any recipe) and makes six more beside it, the first three with the
same objects, renders, balanced test sets and pre-trained shape network (copied); each trains
DGGN's outcome stage and the baseline CNN again (same rate, batch and seed):

* ``<name>_steps``: the same training grasps, ``--steps`` outcome steps for both networks;
* ``<name>_data``: ``--factor`` times the training grasps (``label.job.per_seed`` x factor: the
  same scenes and seed grasps, each perturbed factor times as often; labelled here), the
  recipe's steps;
* ``<name>_data_steps``: both (its labels are copied from ``<name>_data``);
* ``<name>_objects``: ``--object-factor`` times the objects per category (generated into
  ``<name>_objects_set`` beside the workdirs with the base set's seed, so the base's objects are
  among them), the base's test and validation objects kept as they are and every other object in
  training; rendered, labelled and its shape network trained anew (the test scenes and their
  balanced grasps come out the same, since both depend on the object and scene ids alone);
* ``<name>_images``: ``--image-factor`` times the image side (``render.image_size`` and
  ``model.image_size``; the networks' widths unchanged): the base's objects, scenes and both label
  sets (copied: labels do not depend on the images), rendered again and the shape network trained
  anew at that size;
* ``<name>_widths``: ``--width-factor`` times every width of ``[model]`` (the convolutions'
  channels, the identity, state, local and hidden units): the base's objects, renders and labels
  (copied), all three networks trained anew.

    python experiments/more_data.py --workdir runs/quickstart [--recipe quickstart] [--factor 10]
        [--steps 1000] [--object-factor 2] [--image-factor 2] [--width-factor 2]
        [--out experiments/results/more_data_quickstart.json]

Run it again to resume. Reported: per workdir the training grasps and their success rate, the
outcome steps, and both networks' accuracy per elevation (all categories), with the binomial
standard error of one cell; per workdir the wall seconds of its stages over all calls
(``stage_seconds``), and ``wall_s`` for this call alone. About 55 minutes for the quickstart on a
2-core CPU, 19 more for the images variant and 13 for the widths variant. A factor of 1 skips the
objects, images or widths variant.
"""

from __future__ import annotations

import json
import platform
import time
from pathlib import Path

from dggn_jax import layout
from dggn_jax.evaluate import se_points
from dggn_jax.io import read_json
from joint_finetune import (accuracy, copy_parts, eval_grasps, finished_workdir, model_setting, rerun,
                            trained_model, write_result)

# Copied from the finished workdir into every variant: everything but the training labels and the
# outcome networks (and recipe.json: each variant's first run writes its own, with its [label]).
_SHARED = (layout.OBJECTS, layout.RENDERS, layout.LABELS_EVAL, layout.SCENES, layout.XLA_CACHE,
           layout.run_entry("dggn", "shape"))
# The [model] fields --width-factor scales: channel lists and unit counts.
_WIDTHS = ("shape_widths", "decoder_widths", "state_widths", "local_widths", "identity_dim", "state_dim",
           "local_dim", "hidden_dim")
# "label" runs in every variant: on copied shards it only checks them (and counts them in stages.json)
_STAGES = ["label", "train_dggn", "train_baseline", "evaluate"]


def _arguments(ap) -> None:
  ap.add_argument("--factor", type=int, default=10, help="training grasps per seed, times the recipe's")
  ap.add_argument("--steps", type=int, default=1000, help="outcome steps of the *_steps variants")
  ap.add_argument("--object-factor", type=int, default=2, help="objects per category, times the base set's")
  ap.add_argument("--image-factor", type=int, default=2, help="image side, times the recipe's")
  ap.add_argument("--width-factor", type=int, default=2, help="network widths, times the recipe's")


def wider_set(base: Path, factor: int, out: Path) -> Path:
  """``factor`` x the objects per category of ``base``'s generated set, at ``out``: the base's test
  and validation objects (the same objects: same seed, same names, checked by hash) keep their
  split, every other object is a training object. Returns ``out`` (an existing one is reused)."""
  from dggn_jax.io import atomic_write_json
  from dggn_jax.objects.sets import MANIFEST, ObjectSet, _counts, generate_set
  old = ObjectSet.load(base / layout.OBJECTS)
  if old.manifest.get("seed") is None:
    raise SystemExit(f"{base}'s objects are not a generated set (imported meshes); --object-factor needs one")
  if (out / MANIFEST).exists():
    return out
  tmp = out.with_name(out.name + ".tmp")
  counts = {c: n * factor for c, n in old.manifest["per_category"].items()}
  generate_set(tmp, counts, old.manifest["seed"], name=f"{old.name}x{factor}", overwrite=True)
  manifest = read_json(tmp / MANIFEST)
  kept = {e.name: e for e in old.entries if e.split != "train"}
  for o in manifest["objects"]:
    if o["name"] in kept and o["sha256"] != kept[o["name"]].sha256:
      raise SystemExit(f"{o['name']} differs from {base}'s object of that name; the generator changed")
    o["split"] = kept[o["name"]].split if o["name"] in kept else "train"
  manifest["counts"] = _counts(ObjectSet(tmp, manifest).entries)  # the manifest's own counting
  atomic_write_json(tmp / MANIFEST, manifest)
  tmp.rename(out)
  return out


def training_grasps(workdir: Path) -> dict:
  """The label stage's counts of a finished workdir: grasps and their success rate."""
  info = read_json(layout.stages_file(workdir))["label"]
  return {"grasps": info["grasps"], "success_rate": info["success_rate"]}


def stage_seconds(workdir: Path) -> float:
  """Wall seconds of every call of every stage that ran in a workdir (``seconds_all_calls`` of its
  stages.json: resumed calls included, copied parts not)."""
  return round(sum(r.get("seconds_all_calls", r.get("seconds", 0.0))
                   for r in read_json(layout.stages_file(workdir)).values()), 1)


def object_counts(workdir: Path) -> dict:
  """Objects per split of the set a workdir was run on (its recipe's [objects])."""
  from dggn_jax.objects.sets import ObjectSet
  section = read_json(layout.recipe_file(workdir))["objects"]
  root = Path(section["path"]) if section.get("path") else layout.objects_dir(workdir)
  counts = ObjectSet.load(root).manifest["counts"]
  return {k: counts[k] for k in ("train", "val", "test")}


def image_size(workdir: Path) -> int:
  """The side of a workdir's renders (its recipe's [render] image_size)."""
  return read_json(layout.recipe_file(workdir))["render"]["image_size"]


def parameter_counts(workdir: Path) -> dict:
  """Parameters of each trained outcome model in a workdir (DGGN's with its shape network)."""
  from dggn_jax.models import build, parameter_count
  return {model: parameter_count(build(trained_model(workdir, model), abstract=True)[1])
          for model in ("dggn", "baseline")}


def scaled(width, factor: int):
  """A [model] width (an int or a list of channels) times ``factor``."""
  return [c * factor for c in width] if isinstance(width, list) else width * factor


def main(argv=None) -> int:
  args, base = finished_workdir(argv, __doc__, _arguments)
  factors = (args.steps, args.object_factor, args.image_factor, args.width_factor)
  if args.factor < 2 or min(factors) < 1:
    raise SystemExit(f"--factor must be >= 2; --steps, --object-factor, --image-factor and --width-factor "
                     f">= 1; got {args.factor} and {', '.join(map(str, factors))}")
  recipe = read_json(layout.recipe_file(base))
  job, steps = recipe["label"]["job"], recipe["outcome"]["steps"]
  if recipe["baseline"]["steps"] != steps:
    raise SystemExit(f"{base} trained DGGN for {steps} steps and the baseline for "
                     f"{recipe['baseline']['steps']}; this compares one step count for both")
  trained = trained_model(base)
  pinned = (model_setting("pregrasp", trained.pregrasp), model_setting("action_frame", trained.action_frame))
  more = f"label.job.per_seed={job['per_seed'] * args.factor}"
  long = (f"outcome.steps={args.steps}", f"baseline.steps={args.steps}")
  t0 = time.perf_counter()
  variants = {"base": base}
  for suffix, labels_from, sets in (("steps", "base", long), ("data", None, (more,)),
                                    ("data_steps", "data", (more, *long))):
    dest = base.with_name(f"{base.name}_{suffix}")  # an existing one resumes
    copy_parts(base, dest, _SHARED)
    if labels_from is not None:
      copy_parts(variants[labels_from], dest, (layout.LABELS,))
    rerun(args.recipe, dest, _STAGES, *pinned, *sets)
    variants[suffix] = dest
  if args.object_factor > 1:
    objects = wider_set(base, args.object_factor, base.with_name(f"{base.name}_objects_set"))
    dest = base.with_name(f"{base.name}_objects")
    rerun(args.recipe, dest, ["objects", "render", "label", "eval_label", "train_shape", *_STAGES[1:]],
          *pinned, f'objects.path="{objects.resolve()}"')
    variants["objects"] = dest
  if args.image_factor > 1:
    side = image_size(base) * args.image_factor
    dest = base.with_name(f"{base.name}_images")
    copy_parts(base, dest, (layout.OBJECTS, layout.SCENES, layout.LABELS, layout.LABELS_EVAL))
    rerun(args.recipe, dest, ["render", "label", "eval_label", "train_shape", *_STAGES[1:]], *pinned,
          f"render.image_size={side}", f"model.image_size={side}")
    variants["images"] = dest
  if args.width_factor > 1:
    dest = base.with_name(f"{base.name}_widths")
    copy_parts(base, dest, (layout.OBJECTS, layout.SCENES, layout.RENDERS, layout.LABELS, layout.LABELS_EVAL))
    wider = (f"model.{k}={json.dumps(scaled(recipe['model'][k], args.width_factor))}" for k in _WIDTHS)
    rerun(args.recipe, dest, ["label", "train_shape", *_STAGES[1:]], *pinned, *wider)
    variants["widths"] = dest
  n = eval_grasps(base)
  result = {
      "experiment": "more training grasps, outcome steps, objects, pixels or channels, same test sets",
      "recipe": args.recipe, "factor": args.factor, "object_factor": args.object_factor,
      "image_factor": args.image_factor, "width_factor": args.width_factor, "eval_grasps": n,
      "se_points_at_60pct": se_points(n, 0.6),
      "variants": {name: {"workdir": str(w), "training": training_grasps(w), "objects": object_counts(w),
                          "image_size": image_size(w), "parameters": parameter_counts(w),
                          "stage_seconds": stage_seconds(w),
                          "outcome_steps": args.steps if name.endswith("steps") else steps,
                          "accuracy": {m: accuracy(w, m) for m in ("dggn", "baseline")}}
                   for name, w in variants.items()},
      # this call's wall time: a resumed run's is its own call's; "stage_seconds" counts every call
      "wall_s": round(time.perf_counter() - t0, 1), "python": platform.python_version()}
  write_result(result, Path(args.out or f"experiments/results/more_data_{args.recipe}.json"))
  return 0


if __name__ == "__main__":
  raise SystemExit(main())
