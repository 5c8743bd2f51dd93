"""Which of the K modes the model drives (``ModelConfig.selection``).

- ``prior``: the mode the prior p(z | m) finds most likely (the paper's arg-max).
- ``drivable``: the most likely mode whose waypoints all stay off sidewalk and vegetation in the sample's own
  semantic crop (the drivable-area rule of the DAC metric, ``tridentnet.compliance.off_road``); where no mode
  does, the prior's arg-max. The network's inputs are unchanged: the crop is what the model already reads,
  so the rule runs online as it runs in evaluation (docs/decisions.md, the recipe notebook).
"""

from __future__ import annotations

import torch

from tridentnet.compliance import off_road
from tridentnet.errors import TridentError
from tridentnet.models.config import SELECTIONS


def select_modes(means: torch.Tensor, probabilities: torch.Tensor, semantic: torch.Tensor | None,
                 resolution: float, rule: str) -> torch.Tensor:
    """Index (B,) of the mode each sample drives; means (B, K, H, 2) ego frame, probabilities (B, K),
    semantic (B, S, S) class ids (needed by ``drivable`` only)."""
    if rule == "prior":
        return probabilities.argmax(-1)
    if rule != "drivable":
        raise TridentError(f"unknown mode selection {rule!r}; choose one of {', '.join(SELECTIONS)}")
    if semantic is None:
        raise TridentError("mode selection 'drivable' needs the semantic crop")
    drivable = ~off_road(means, semantic, resolution).any(-1)  # (B, K)
    # probabilities lie in [0, 1]: lowering every off-road mode by 2 ranks all drivable modes first
    return torch.where(drivable, probabilities, probabilities - 2.0).argmax(-1)
