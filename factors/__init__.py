"""GTSAM custom factors over the model's residual functions (docs/smoother.md §Factor graph, §Factor
adapter)."""

from slam5g.factors.adapter import FactorShapeError, custom_factor, noise_model
from slam5g.factors.channel import channel_factor, diffuse_factor, los_factor
from slam5g.factors.vehicle import motion_factor, prior_factor

__all__ = [
    "FactorShapeError",
    "channel_factor",
    "custom_factor",
    "diffuse_factor",
    "los_factor",
    "motion_factor",
    "noise_model",
    "prior_factor",
]
