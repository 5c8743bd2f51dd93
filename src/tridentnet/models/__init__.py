"""Models: TridentNetV2 (graph plan) and the TridentNet baseline (raster plan), with their configs.

The configs (``models.config``, ``models.recipes``) import no torch, so the command line can be built from them
quickly; the networks (``models.networks``) are imported on first use of one of their names."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from tridentnet.models.config import ModelConfig

if TYPE_CHECKING:
    from tridentnet.models.networks import (
        Generation,
        TrajectoryGenerator,
        TridentNet,
        TridentNetV2,
        build_model,
        count_parameters,
    )

_NETWORKS = ("Generation", "TrajectoryGenerator", "TridentNet", "TridentNetV2", "build_model", "count_parameters")

__all__ = ["Generation", "ModelConfig", "TrajectoryGenerator", "TridentNet", "TridentNetV2", "build_model",
           "count_parameters"]


def __getattr__(name: str) -> Any:
    if name in _NETWORKS:
        from tridentnet.models import networks

        return getattr(networks, name)
    raise AttributeError(f"module 'tridentnet.models' has no attribute {name!r}")
