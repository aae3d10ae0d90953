"""Flax NNX models behind a functional boundary: build once, then plain pytrees and pure functions."""

from dggn_jax.models.config import ModelConfig
from dggn_jax.models.networks import DGGN, OutcomeNet, ShapeNet, build, parameter_count, preprocess_rgbd

__all__ = ["ModelConfig", "DGGN", "OutcomeNet", "ShapeNet", "build", "parameter_count", "preprocess_rgbd"]
