"""Training configs: frozen dataclasses, loaded from TOML recipes, overridable on the command line."""

from __future__ import annotations

import dataclasses
import math

from dggn_jax import configs


# Per stage, the validation metrics ``keep_best`` may select by, and whether higher is better.
BEST_METRICS = {"shape": {"loss": False}, "outcome": {"loss": False, "accuracy": True}}


@dataclasses.dataclass(frozen=True)
class TrainConfig:
  """One training stage. ``stage="shape"`` pre-trains the shape network (paper: 400K iterations x
  batch 4, Adam 1e-5); ``stage="outcome"`` trains the state encoder and outcome predictor with the
  shape network fixed (paper: 200K x 4, Adam 3e-6; the baseline CNN: 1e-5)."""
  stage: str = "shape"
  steps: int = 1000
  batch_size: int = 32
  learning_rate: float = 1e-4
  optimizer: str = "adam"  # "adam" (the paper's) or "sgd" (plain, e.g. for exact-equality tests)
  views_per_scene: int = 4  # multi-view supervision: views per scene in each shape sample
  lambda_depth: float = 0.5  # paper's lambda_D (L1 on foreground depth)
  lambda_mask: float = 10.0  # paper's lambda_M (L2 on silhouette)
  train_elevations: tuple[float, ...] = (15.0, 45.0)  # the paper trains on these two only
  freeze_shape: bool = True  # stage 2 as in the paper; False fine-tunes jointly
  # Outcome stage of the geometry-aware model: take the local view from the scene's true voxels
  # instead of the predicted grid (the oracle row: the ceiling of the geometry pathway).
  true_geometry: bool = False
  # Outcome stage: draw successes and failures equally often (training and validation). The
  # labels' natural success rate is low (measured 9-15 %); unbalanced batches teach a classifier
  # that says 'fail' to everything, which scores 50 % on the balanced evaluation sets.
  balanced_batches: bool = True
  eval_every: int = 200  # steps between validation passes (an "epoch" here)
  val_batches: int = 4  # batches of batch_size validation samples per pass (fixed draws)
  # Model selection: the parameters of the validation pass with the lowest "loss" or the highest
  # "accuracy" (outcome stage) are kept (W/train/RUN/best/) and are what later stages use; None:
  # the final state. An outcome network overfits its few thousand labelled scenes within a few
  # thousand steps (vr101 DGGN val loss 0.61 at step 200, 1.78 at 3,200): selection makes the
  # tables independent of how many steps a time budget allowed.
  keep_best: str | None = None
  checkpoint_every: int = 200
  log_every: int = 20
  seed: int = 0
  grad_clip: float = 10.0
  # Wall-clock cap (seconds) on one call of the stage, compile included: the run stops at the
  # first logged step (every `log_every`) past it, validates and checkpoints there, and a later
  # call resumes towards `steps`. None: no cap. For fitting a recipe into a fixed time.
  time_budget_s: float | None = None

  def __post_init__(self):
    if self.stage not in ("shape", "outcome"):
      raise ValueError(f"stage must be 'shape' or 'outcome', got {self.stage!r}")
    for name in ("steps", "batch_size", "views_per_scene", "eval_every", "val_batches",
                 "checkpoint_every", "log_every"):
      if int(getattr(self, name)) < 1:
        raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
    if self.optimizer not in ("adam", "sgd"):
      raise ValueError(f"optimizer must be 'adam' or 'sgd', got {self.optimizer!r}")
    if self.keep_best is not None and self.keep_best not in BEST_METRICS[self.stage]:
      raise ValueError(f"keep_best must be one of {sorted(BEST_METRICS[self.stage])} for the "
                       f"{self.stage} stage (or absent: the final state), got {self.keep_best!r}")
    if self.true_geometry and self.stage != "outcome":
      raise ValueError("true_geometry (the oracle's true voxels) applies to the outcome stage only")
    if self.time_budget_s is not None and not float(self.time_budget_s) > 0:
      raise ValueError(f"time_budget_s must be positive (or absent for no cap), got {self.time_budget_s}")
    if not (math.isfinite(self.learning_rate) and self.learning_rate > 0):
      raise ValueError(f"learning_rate must be positive and finite, got {self.learning_rate}")
    if not (math.isfinite(self.grad_clip) and self.grad_clip > 0):
      raise ValueError(f"grad_clip (the global gradient-norm cap) must be positive and finite, got {self.grad_clip}")
    for name in ("lambda_depth", "lambda_mask"):
      v = getattr(self, name)
      if not (math.isfinite(v) and v >= 0):
        raise ValueError(f"{name} (a loss weight) must be finite and >= 0, got {v}")

  def to_dict(self) -> dict:
    return dataclasses.asdict(self)

  @classmethod
  def from_dict(cls, d: dict) -> "TrainConfig":
    return configs.from_dict(cls, d, "training config")
