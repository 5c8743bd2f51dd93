"""Models: TridentNetV2 (graph plan) and the TridentNet baseline (raster plan), with their configs."""

from tridentnet.models.config import ModelConfig
from tridentnet.models.networks import (
    Generation,
    TrajectoryGenerator,
    TridentNet,
    TridentNetV2,
    build_model,
    count_parameters,
)

__all__ = [
    "Generation",
    "ModelConfig",
    "TrajectoryGenerator",
    "TridentNet",
    "TridentNetV2",
    "build_model",
    "count_parameters",
]
