"""The paper's metrics (ADE, FDE, MDE, DAC) and ours (minADE_k, minFDE_k, miss rate, mixture NLL)."""

from tridentnet.metrics.classes import (
    DisplacementErrors,
    DrivableAreaCompliance,
    MultiModalErrors,
    TrajectoryMetrics,
)
from tridentnet.metrics.functional import (
    displacement_errors,
    drivable_area_compliance,
    half_horizon,
    min_k_errors,
    mixture_nll,
)

__all__ = [
    "DisplacementErrors",
    "DrivableAreaCompliance",
    "MultiModalErrors",
    "TrajectoryMetrics",
    "displacement_errors",
    "drivable_area_compliance",
    "half_horizon",
    "min_k_errors",
    "mixture_nll",
]
