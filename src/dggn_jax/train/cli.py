"""``dggn train``: the paper's two training stages on a workdir made by ``dggn render`` and ``dggn label``.

    dggn train --workdir W --stage shape                      # stage 1: shape network (DGGN only)
    dggn train --workdir W --stage outcome --model dggn       # stage 2: outcome net, shape net fixed
    dggn train --workdir W --stage outcome --model baseline   # the baseline CNN

Each run lives in ``W/train/<model>-<stage>/`` (checkpoints with their configs, metrics.jsonl) and
resumes from its last checkpoint unless ``--no-resume``. Stage 2 of DGGN starts from the latest
shape checkpoint in ``W/train/dggn-shape/``.

A workdir made by ``dggn reproduce``/``quickstart`` keeps its recipe (``W/recipe.json``): its
[model] and the stage's training section ([shape], [outcome] or [baseline]) are the defaults here,
so a run continues the pipeline's own. Elsewhere the defaults are the standard model at the renders'
size. The flags below change either. The outcome networks draw the hand the labels were made with.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
from pathlib import Path

from dggn_jax import layout
from dggn_jax.models import ModelConfig
from dggn_jax.train.config import TrainConfig


def load_params(directory: Path, model_cfg: ModelConfig):
  """Parameters of the run in ``directory`` (built for ``model_cfg``): its best validation pass's
  if its last call kept one (``keep_best``), else its latest checkpoint's."""
  from dggn_jax.models import build
  from dggn_jax.train import steps
  from dggn_jax.train.checkpoint import BestParams, Checkpointer, config_diff, load_config
  from dggn_jax.train.loop import trainable_part
  stored = load_config(layout.checkpoints_dir(directory))
  trained = ModelConfig.from_dict(stored["model"])
  # A shape network is used by both models and by either action frame; an outcome network only
  # by the config it was trained with (whichever model: use_geometry is the caller's).
  if stored["train"].get("stage") == "shape":
    a, b = trained.shape_part(), model_cfg.shape_part()
  else:
    a, b = dataclasses.replace(trained, use_geometry=model_cfg.use_geometry), model_cfg
  if a != b:
    diff = config_diff(dataclasses.asdict(a), dataclasses.asdict(b))
    raise ValueError(f"the network in {directory} was trained with another model config "
                     f"({'; '.join(diff[:4])}); use the same model settings as its stage "
                     f"(e.g. --image-size/--depth-mode/--dtype/--projector-impl/--pregrasp, recipe [model]; "
                     f"the hand: recipe [gripper], or the labels' for dggn train), "
                     f"or retrain it")
  _, params = build(trained, abstract=True)  # the restore's target: shapes, no initialisation
  best = BestParams(layout.best_dir(directory))
  if best.selection() is not None:
    try:  # the pick of the run's best validation pass, if it made one
      return best.restore(params)
    finally:
      best.close()
  train_cfg = TrainConfig.from_dict(stored["train"])  # stored minus the schedule: defaults fill it
  tx = steps.make_optimizer(train_cfg, params, trainable_part(trained, train_cfg))
  ckpt = Checkpointer(layout.checkpoints_dir(directory), stored)
  state = ckpt.restore(steps.abstract_state(params, tx))
  ckpt.close()
  return state.params


_MODEL_FLAGS = ("image_size", "projector_impl", "dtype", "depth_mode", "pregrasp")


def configs_for(args, image_size: int):
  """(ModelConfig, TrainConfig) of a ``dggn train`` call. A workdir made by a recipe
  (``W/recipe.json``) trains with that recipe's [model] and training section (the networks the
  pipeline's later stages load); otherwise the defaults at the renders' size. Flags override both."""
  from dggn_jax.recipe import TRAIN_SECTIONS, stored_recipe
  stored = layout.recipe_file(args.workdir)
  recipe = stored_recipe(stored) if stored.exists() else None
  if recipe is not None:
    print(f"model and training settings: {stored} ([model], [{TRAIN_SECTIONS[args.model, args.stage]}]), "
          "flags over them")
  flags = {k: getattr(args, k) for k in _MODEL_FLAGS if getattr(args, k) is not None}
  if args.stage == "outcome":  # the outcome network draws the hand the grasps were labelled with
    from dggn_jax.data.shards import labelled_gripper
    flags["gripper"] = labelled_gripper(layout.labels_dir(args.workdir))
  flags["use_geometry"] = args.model == "dggn"
  # one construction with the flags: a size the defaults cannot take may suit the flags' widths
  model = dataclasses.replace(recipe.model, **flags) if recipe else \
      ModelConfig(**{"image_size": image_size, **flags})
  if model.image_size != image_size:
    raise ValueError(f"the renders in {layout.renders_dir(args.workdir)} are {image_size} px but the model expects "
                     f"{model.image_size} px; give --image-size {image_size} or render at {model.image_size}")
  train = recipe.training(args.model, args.stage) if recipe else TrainConfig(stage=args.stage)
  overrides = {k: v for k, v in {"steps": args.steps, "batch_size": args.batch_size,
                                 "learning_rate": args.lr, "seed": args.seed,
                                 "eval_every": args.eval_every,
                                 "checkpoint_every": args.checkpoint_every,
                                 "time_budget_s": args.time_budget}.items() if v is not None}
  if args.keep_best is not None:
    overrides["keep_best"] = None if args.keep_best == "off" else args.keep_best
  if args.joint:
    overrides["freeze_shape"] = False
  return model, dataclasses.replace(train, **overrides)


def main(args) -> int:
  from dggn_jax.train.checkpoint import has_config
  from dggn_jax.train.datasets import load_stage_data, render_size
  from dggn_jax.train.loop import train_stage
  if args.stage == "shape" and args.model != "dggn":
    raise ValueError("only DGGN has a shape network: use --model dggn with --stage shape")
  # Settings and the shape checkpoint are checked before the renders load (minutes on a big workdir).
  model_cfg, cfg = configs_for(args, render_size(args.workdir))
  init = None
  if args.stage == "outcome" and args.model == "dggn":
    shape_dir = layout.run_dir(args.workdir, "dggn", "shape")
    if not has_config(layout.checkpoints_dir(shape_dir)):
      raise FileNotFoundError(f"no pre-trained shape network in {shape_dir}; run "
                              f"`dggn train --workdir {args.workdir} --stage shape` first")
    init = load_params(shape_dir, model_cfg)
  data = load_stage_data(args.workdir, grasps=args.stage == "outcome")
  directory = layout.run_dir(args.workdir, args.model, args.stage)
  if args.no_resume and directory.exists():
    import shutil
    print(f"--no-resume: removing the earlier run in {directory}")
    shutil.rmtree(directory)
  out = train_stage(model_cfg, cfg, data, directory, init_params=init)
  out.pop("params")
  print(json.dumps(out, indent=2))
  return 0


def register(subparsers) -> None:
  p = subparsers.add_parser("train", help="train the shape network, DGGN or the baseline",
                            description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
  p.add_argument("--workdir", type=Path, required=True, help="workdir with renders/ and labels/")
  p.add_argument("--stage", choices=("shape", "outcome"), required=True,
                 help="shape: stage 1 (the shape network); outcome: stage 2 (the outcome network)")
  p.add_argument("--model", choices=("dggn", "baseline"), default="dggn",
                 help="outcome stage: DGGN (with the shape network's geometry) or the baseline CNN "
                 "(without); default dggn")
  p.add_argument("--steps", type=int, help=f"training steps (default: the recipe's, else {TrainConfig.steps})")
  p.add_argument("--batch-size", type=int, help=f"global batch (default: the recipe's, else {TrainConfig.batch_size})")
  p.add_argument("--lr", type=float, help=f"Adam learning rate (default: the recipe's, else {TrainConfig.learning_rate})")
  p.add_argument("--seed", type=int, help=f"initialisation and the batches drawn (default: the recipe's, else {TrainConfig.seed})")
  p.add_argument("--eval-every", type=int,
                 help=f"steps between validation passes (default: the recipe's, else {TrainConfig.eval_every})")
  p.add_argument("--checkpoint-every", type=int,
                 help=f"steps between checkpoints (default: the recipe's, else {TrainConfig.checkpoint_every})")
  p.add_argument("--keep-best", choices=("loss", "accuracy", "off"),
                 help="use the parameters of the validation pass with the lowest loss or (outcome "
                 "stage) the highest accuracy, kept in RUN/best/, instead of the final state; off: "
                 "the final state (default: the recipe's, else off)")
  p.add_argument("--time-budget", type=float, metavar="SECONDS",
                 help="stop this call after SECONDS (compile included), checkpointed; a later call resumes")
  p.add_argument("--joint", action="store_true", help="stage 2: fine-tune the shape network too")
  d = ModelConfig()
  p.add_argument("--image-size", type=int, help="render size the model expects (default: the renders')")
  p.add_argument("--projector-impl", choices=("xla", "pallas"), help=f"default {d.projector_impl}; pallas on GPU")
  p.add_argument("--depth-mode", choices=("hard", "blend", "expected"), help=f"default {d.depth_mode}")
  p.add_argument("--dtype", choices=("float32", "bfloat16"), help=f"default {d.dtype}")
  p.add_argument("--pregrasp", choices=("gripper", "scene"),
                 help="outcome stage: the state encoder sees the gripper drawn into the scene at the "
                      f"grasp pose (the paper's pre-grasp image) or the static scene alone (default {d.pregrasp})")
  p.add_argument("--no-resume", action="store_true", help="start over instead of resuming")
  p.set_defaults(func=main)
