"""TridentNetV2 (graph plan) and TridentNet (rasterized plan): the two trajectory generators."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch import nn

from tridentnet.errors import TridentError
from tridentnet.models.config import ModelConfig
from tridentnet.models.cvae import Modes, TrajectoryCVAE, cvae_loss_terms, share_at_bounds
from tridentnet.models.encoders import ConvEncoder, GraphPlanEncoder, GraphTransformerEncoder
from tridentnet.models.offroad import offroad_field, offroad_penalty
from tridentnet.models.selection import select_modes
from tridentnet.semantic import PALETTE


@dataclass
class Generation:
    """The multimodal output of :meth:`TrajectoryGenerator.generate` for a batch."""

    means: torch.Tensor  # (B, K, H, 2)
    covariances: torch.Tensor  # (B, K, H, 2, 2)
    probabilities: torch.Tensor  # (B, K) prior p(z | m)
    trajectory: torch.Tensor  # (B, H, 2) mean of the chosen mode
    chosen: torch.Tensor  # (B,) index of that mode: the prior's arg-max, or the config's selection rule's pick


class SemanticEncoder(nn.Module):
    palette: torch.Tensor  # (C, 3) buffer
    blocks: torch.Tensor  # (C^4, 3) buffer, or (0, 3)
    """Class-id crop (B, S, S) -> embedding (B, 1024): palette colours, resize, normalise, conv stack.

    With the area resize at exactly half size (the default 400 -> 200), colours, resize and normalisation are
    one table lookup: each output pixel is the mean of its 2 x 2 block's normalised class colours, so the
    block's four class ids index a table of C^4 precomputed pixels (the same numbers as the three steps, to
    float rounding; ``tests/test_models.py``)."""

    def __init__(self, config: ModelConfig) -> None:
        super().__init__()
        self.register_buffer("palette", torch.from_numpy(PALETTE.astype("float32")), persistent=False)
        self.encoder = ConvEncoder(config.semantic)
        self.classes = len(PALETTE)
        half = config.semantic.resize == "area" and config.crop_size == 2 * config.semantic.input_size
        self.register_buffer("blocks", self._block_table() if half else torch.zeros(0, 3), persistent=False)

    def _block_table(self) -> torch.Tensor:
        """(C^4, 3): the normalised mean colour of every 2 x 2 block of class ids (a, b, c, d), row-major."""
        cfg = self.encoder.config
        colour = (PALETTE.astype("float64") / 255.0 - cfg.shift - np.array(cfg.mean)) / np.array(cfg.std)  # (C, 3)
        c = self.classes
        a, b, d, e = np.meshgrid(*[np.arange(c)] * 4, indexing="ij")
        table = (colour[a] + colour[b] + colour[d] + colour[e]) / 4.0  # (C, C, C, C, 3)
        return torch.from_numpy(table.reshape(c ** 4, 3).astype("float32"))

    def preprocess(self, semantic: torch.Tensor) -> torch.Tensor:
        """(B, S, S) class ids -> (B, 3, input_size, input_size) normalised encoder input."""
        if self.blocks.numel():
            ids = semantic.short()  # int16: the codes reach C^4 - 1 = 1,295; a third faster than int32 here
            c = self.classes
            code = ((ids[:, 0::2, 0::2] * c + ids[:, 0::2, 1::2]) * c + ids[:, 1::2, 0::2]) * c + ids[:, 1::2, 1::2]
            b, h, w = code.shape
            pixels = self.blocks.index_select(0, code.reshape(-1).int()).view(b, h, w, 3)
            return pixels.permute(0, 3, 1, 2)  # (B, 3, S/2, S/2), channels-last in memory
        rgb = self.palette[semantic.long()].permute(0, 3, 1, 2)  # (B, 3, S, S)
        return self.encoder.normalise(rgb).to(self.blocks.dtype)  # the network's dtype (bf16 inference)

    def preprocess_numpy(self, semantic: np.ndarray) -> np.ndarray | None:
        """``preprocess`` in NumPy, the same numbers: (B, S, S) uint8 class ids -> (B, 3, S/2, S/2) float32,
        contiguous. For a caller whose own threads run next (ONNX Runtime, tridentnet.models.onnx): PyTorch's
        parallel elementwise operations leave their OpenMP threads spinning, which halves the next library's
        speed on two cores. Only with the block table (area resize at half size); else None."""
        if not self.blocks.numel():
            return None
        c = self.classes
        if c * c <= 256:  # each row pair's code in uint8, then one uint16 product: 1.6x faster than in int16
            top = semantic[:, 0::2, 0::2] * np.uint8(c)
            top += semantic[:, 0::2, 1::2]
            bottom = semantic[:, 1::2, 0::2] * np.uint8(c)
            bottom += semantic[:, 1::2, 1::2]
            code = top.astype(np.uint16)
            code *= c * c
            code += bottom
        else:
            ids = semantic.astype(np.int32)
            code = ((ids[:, 0::2, 0::2] * c + ids[:, 0::2, 1::2]) * c + ids[:, 1::2, 0::2]) * c + ids[:, 1::2, 1::2]
        planar = self.blocks.t().contiguous().float().numpy()  # (3, C^4): each channel gathered as one plane
        out = np.empty((len(code), 3, *code.shape[1:]), np.float32)
        for b in range(len(code)):  # per sample: a planar gather is already in (3, h, w) order
            np.take(planar, code[b], axis=1, out=out[b])
        return out

    def forward(self, semantic: torch.Tensor) -> torch.Tensor:
        return self.encoder.embed(self.preprocess(semantic))


def _float32(like: torch.Tensor) -> torch.autocast:
    """A region where autocast is off: the CVAE's arithmetic stays float32 under bf16 mixed precision."""
    return torch.autocast(device_type=like.device.type, enabled=False)


class TrajectoryGenerator(nn.Module):
    """Semantic encoder + plan encoder + CVAE. Subclasses choose the plan encoder and its input."""

    plan_key: str

    def __init__(self, config: ModelConfig, plan_encoder: nn.Module, plan_dim: int) -> None:
        super().__init__()
        self.config = config
        self.semantic_encoder = SemanticEncoder(config)
        self.plan_encoder = plan_encoder
        self.cvae = TrajectoryCVAE(config.cvae, plan_dim, config.semantic.out_dim)
        self.context_stats: dict[str, torch.Tensor] = {}  # the last training batch's embedding spreads

    @property
    def sign(self) -> float:
        """+1, or -1 where the network computes in the authors' frame (ours with both axes negated)."""
        return -1.0 if self.config.frame == "authors" else 1.0

    def _plan(self, batch: dict[str, torch.Tensor]) -> torch.Tensor:
        if self.plan_key not in batch:
            raise TridentError(f"{self.config.name} needs '{self.plan_key}' in the batch")
        plan = batch[self.plan_key]
        if self.sign < 0 and self.plan_key == "plan":  # (B, N, 3): negate px, py; keep the feature code
            plan = plan * plan.new_tensor([-1.0, -1.0, 1.0])
        return plan

    def context(self, batch: dict[str, torch.Tensor], encoder_input: torch.Tensor | None = None) -> torch.Tensor:
        """h_m (B, 128) from the batch's plan and semantic crop. ``encoder_input``: the semantic encoder's input
        (B, 3, s, s), ``semantic_encoder.preprocess(batch["semantic"])``, where it was computed already (the
        onnx backend computes it in PyTorch, outside its graph).

        Mixed precision stops here: the encoders (nearly all the arithmetic) may run in bfloat16 (under
        autocast, or converted by tridentnet.models.fast), the CVAE always runs in float32 — its waypoints
        are metres up to 30 m, which bfloat16's 8-bit mantissa would round to ~0.1 m (results/speed/README.md)."""
        plan = self._plan(batch)
        h_plan = self.plan_encoder(plan.to(self.plan_encoder_dtype))
        if self.config.inputs == "plan":  # the ablation without the semantic map: nothing of it reaches the CVAE
            h_sem = h_plan.new_zeros(h_plan.shape[0], self.config.semantic.out_dim)
        elif encoder_input is None:
            h_sem = self.semantic_encoder(batch["semantic"])
        else:
            h_sem = self.semantic_encoder.encoder.embed(encoder_input)
        if self.config.inputs == "map":  # the ablation without the plan
            h_plan = torch.zeros_like(h_plan)
        if self.training:  # how much the embeddings vary across the batch: ~0 is an encoder that died
            self.context_stats = {"semantic_spread": h_sem.detach().float().std(0).mean(),
                                  "plan_spread": h_plan.detach().float().std(0).mean()}
        with _float32(h_sem):
            return self.cvae.context(h_plan.float(), h_sem.float())

    @property
    def plan_encoder_dtype(self) -> torch.dtype:
        """float32, or bfloat16 where it was converted (its buffers follow .to() as its weights do)."""
        return next(b for b in self.plan_encoder.buffers() if b.is_floating_point()).dtype

    def decode(self, h_m: torch.Tensor) -> Modes:
        """The K modes in the ego frame."""
        modes = self.cvae.decode(h_m)
        return modes if self.sign > 0 else Modes(-modes.means, modes.covariances)

    def forward(self, batch: dict[str, torch.Tensor], top_k: int = 1,
                ll_pull: float | None = None) -> dict[str, torch.Tensor]:
        """Training forward: loss and its terms; needs batch['target'] (B, H, 2). ``top_k``: how many of the
        modes nearest the truth the winner-takes-all MSE trains; ``ll_pull``: the share of the likelihood's
        gradient the modes other than the closest get this step (None: the config's) (``cvae_loss_terms``)."""
        h_m = self.context(batch)
        with _float32(h_m):
            return self._loss(h_m, batch, top_k, ll_pull)

    def _loss(self, h_m: torch.Tensor, batch: dict[str, torch.Tensor], top_k: int = 1,
              ll_pull: float | None = None) -> dict[str, torch.Tensor]:
        modes = self.decode(h_m)
        # the posterior reads the target in the network's frame; the loss terms do not depend on the frame
        posterior = self.cvae.posterior_logits(h_m, self.sign * batch["target"])
        prior = self.cvae.prior_logits(h_m)
        per_sample = cvae_loss_terms(modes, posterior, prior, batch["target"], self.config.loss, top_k=top_k,
                                     ll_pull=ll_pull)  # each (B,)
        terms = {name: value.mean() for name, value in per_sample.items()}
        if self.training:
            terms.update(self._diagnostics(modes, prior, posterior))
            worst = per_sample["loss"].detach().argmax()  # the batch's worst sample: a spike's likely cause
            terms["diag_worst_loss"] = per_sample["loss"].detach()[worst]
            if "index" in batch:
                terms["diag_worst_index"] = batch["index"][worst].to(terms["loss"].dtype)
        weight = self.config.loss.offroad_weight
        if weight > 0:
            field = offroad_field(batch["semantic"], self.config.resolution,
                                  self.config.loss.offroad_margin)  # (B, 1, S, S)
            terms["offroad"] = offroad_penalty(modes.means, field, self.config.resolution).mean()
            terms["loss"] = terms["loss"] + weight * terms["offroad"]
        return terms

    @torch.no_grad()
    def _diagnostics(self, modes: Modes, prior: torch.Tensor, posterior: torch.Tensor) -> dict[str, torch.Tensor]:
        """Where the bounds act, as shares of this batch (training.diagnostics): variances at var_min / var_max,
        prior and posterior logits at +-logit_clamp; and the plan encoder's attention statistics."""
        cfg = self.config.cvae
        soft = cfg.bounds == "soft"
        variances = torch.diagonal(modes.covariances, dim1=-2, dim2=-1)  # (B, K, H, 2)
        stats = {
            "diag_var_at_bound": share_at_bounds(variances, cfg.var_min, cfg.var_max, soft),
            "diag_var_at_min": (variances <= cfg.var_min + (0.01 * (cfg.var_max - cfg.var_min) if soft else 0.0))
            .float().mean(),
            "diag_prior_logit_at_bound": share_at_bounds(prior, -cfg.logit_clamp, cfg.logit_clamp, soft),
            "diag_posterior_logit_at_bound": share_at_bounds(posterior, -cfg.logit_clamp, cfg.logit_clamp, soft),
        }
        stats.update({f"diag_{k}": v for k, v in getattr(self.plan_encoder, "stats", {}).items()})
        stats.update({f"diag_{k}": v for k, v in self.context_stats.items()})
        return stats

    @torch.no_grad()
    def generate(self, batch: dict[str, torch.Tensor]) -> Generation:
        h_m = self.context(batch)
        return self.generate_from_context(h_m, batch["semantic"])

    def generate_from_context(self, h_m: torch.Tensor, semantic: torch.Tensor | None = None) -> Generation:
        """The modes from h_m (B, 128); ``semantic`` (B, S, S), the crop h_m was computed from, is read by the
        ``drivable`` mode selection."""
        with _float32(h_m):
            modes = self.decode(h_m)
            probabilities = self.cvae.prior_logits(h_m).softmax(-1)  # (B, K)
        chosen = select_modes(modes.means, probabilities, semantic, self.config.resolution,
                              self.config.selection)  # (B,)
        _, _, h, _ = modes.means.shape
        index = chosen[:, None, None, None].expand(-1, 1, h, 2)  # (B, 1, H, 2)
        trajectory = modes.means.gather(1, index).squeeze(1)  # (B, H, 2)
        return Generation(modes.means, modes.covariances, probabilities, trajectory, chosen)


class TridentNetV2(TrajectoryGenerator):
    """Graph global plan (B, P + F, 3) encoded by self-attention: the paper's encoder (Eq. 2), or the
    ``transformer`` one (GraphEncoderConfig.encoder)."""

    plan_key = "plan"

    def __init__(self, config: ModelConfig) -> None:
        encoder = GraphTransformerEncoder(config.graph) if config.graph.encoder == "transformer" \
            else GraphPlanEncoder(config.graph)
        super().__init__(config, encoder, config.graph.out_dim)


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
