"""TridentNetV2 (graph plan) and TridentNet (rasterized plan): the two trajectory generators."""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

from tridentnet import TridentError
from tridentnet.models.config import ModelConfig
from tridentnet.models.cvae import Modes, TrajectoryCVAE, cvae_loss
from tridentnet.models.encoders import ConvEncoder, GraphPlanEncoder
from tridentnet.models.offroad import offroad_field, offroad_penalty
from tridentnet.semantic import PALETTE


@dataclass
class Generation:
    """The multimodal output of :meth:`TrajectoryGenerator.generate` for a batch."""

    means: torch.Tensor  # (B, K, H, 2)
    covariances: torch.Tensor  # (B, K, H, 2, 2)
    probabilities: torch.Tensor  # (B, K) prior p(z | m)
    trajectory: torch.Tensor  # (B, H, 2) mean of the arg-max prior mode


class SemanticEncoder(nn.Module):
    """Class-id crop (B, S, S) -> embedding (B, 1024): palette colours, resize, normalise, conv stack."""

    def __init__(self, config: ModelConfig) -> None:
        super().__init__()
        self.register_buffer("palette", torch.from_numpy(PALETTE.astype("float32")), persistent=False)
        self.encoder = ConvEncoder(config.semantic)

    def forward(self, semantic: torch.Tensor) -> torch.Tensor:
        rgb = self.palette[semantic.long()].permute(0, 3, 1, 2)  # (B, 3, S, S)
        return self.encoder(rgb)


class TrajectoryGenerator(nn.Module):
    """Semantic encoder + plan encoder + CVAE. Subclasses choose the plan encoder and its input."""

    plan_key: str

    def __init__(self, config: ModelConfig, plan_encoder: nn.Module, plan_dim: int) -> None:
        super().__init__()
        self.config = config
        self.semantic_encoder = SemanticEncoder(config)
        self.plan_encoder = plan_encoder
        self.cvae = TrajectoryCVAE(config.cvae, plan_dim, config.semantic.out_dim)

    def context(self, batch: dict[str, torch.Tensor]) -> torch.Tensor:
        """h_m (B, 128) from the batch's plan and semantic crop."""
        if self.plan_key not in batch:
            raise TridentError(f"{self.config.name} needs '{self.plan_key}' in the batch")
        h_plan = self.plan_encoder(batch[self.plan_key])
        h_sem = self.semantic_encoder(batch["semantic"])
        return self.cvae.context(h_plan, h_sem)

    def forward(self, batch: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        """Training forward: loss and its terms; needs batch['target'] (B, H, 2)."""
        h_m = self.context(batch)
        modes = self.cvae.decode(h_m)
        posterior = self.cvae.posterior_logits(h_m, batch["target"])
        terms = cvae_loss(modes, posterior, self.cvae.prior_logits(h_m), batch["target"], self.config.loss)
        weight = self.config.loss.offroad_weight
        if weight > 0:
            field = offroad_field(batch["semantic"], self.config.resolution)  # (B, 1, S, S)
            terms["offroad"] = offroad_penalty(modes.means, field, self.config.resolution).mean()
            terms["loss"] = terms["loss"] + weight * terms["offroad"]
        return terms

    @torch.no_grad()
    def generate(self, batch: dict[str, torch.Tensor]) -> Generation:
        h_m = self.context(batch)
        return self.generate_from_context(h_m)

    def generate_from_context(self, h_m: torch.Tensor) -> Generation:
        modes: Modes = self.cvae.decode(h_m)
        probabilities = self.cvae.prior_logits(h_m).softmax(-1)  # (B, K)
        best = probabilities.argmax(-1)  # (B,)
        trajectory = modes.means[torch.arange(h_m.shape[0], device=h_m.device), best]  # (B, H, 2)
        return Generation(modes.means, modes.covariances, probabilities, trajectory)


class TridentNetV2(TrajectoryGenerator):
    """Graph global plan (B, P + F, 3) encoded by self-attention."""

    plan_key = "plan"

    def __init__(self, config: ModelConfig) -> None:
        super().__init__(config, GraphPlanEncoder(config.graph), config.graph.out_dim)


class TridentNet(TrajectoryGenerator):
    """Rasterized global plan (B, 3, 200, 200) uint8 encoded by the conv stack (the baseline)."""

    plan_key = "raster"

    def __init__(self, config: ModelConfig) -> None:
        super().__init__(config, ConvEncoder(config.raster), config.raster.out_dim)


def build_model(config: ModelConfig) -> TrajectoryGenerator:
    """The network a config describes, Xavier-uniform initialised."""
    model: TrajectoryGenerator = TridentNetV2(config) if config.model == "tridentnet_v2" else TridentNet(config)
    for name, param in model.named_parameters():
        if param.dim() >= 2 and "weight" in name:
            nn.init.xavier_uniform_(param)
    return model


def count_parameters(model: nn.Module) -> int:
    return sum(p.numel() for p in model.parameters())
