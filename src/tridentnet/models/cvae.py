"""The conditional VAE shared by both models: fusion, categorical prior / posterior, GRU decoder, loss."""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn

from tridentnet.models.config import CVAEConfig, LossConfig


@dataclass
class Modes:
    """All K decoded modes of a batch."""

    means: torch.Tensor  # (B, K, H, 2) metres, ego frame
    covariances: torch.Tensor  # (B, K, H, 2, 2)


def centre_and_clamp(logits: torch.Tensor, limit: float) -> torch.Tensor:
    """Mean-centred logits clamped to +-limit: (B, K) -> (B, K)."""
    return (logits - logits.mean(-1, keepdim=True)).clamp(-limit, limit)


def gaussian_log_prob(y: torch.Tensor, mean: torch.Tensor, cov: torch.Tensor) -> torch.Tensor:
    """log N(y; mean, cov) of bivariate Gaussians; y, mean (..., 2), cov (..., 2, 2) -> (...)."""
    a, b, c = cov[..., 0, 0], cov[..., 0, 1], cov[..., 1, 1]
    det = a * c - b * b
    dx, dy = (y - mean).unbind(-1)
    maha = (c * dx * dx - 2.0 * b * dx * dy + a * dy * dy) / det
    return -math.log(2.0 * math.pi) - 0.5 * torch.log(det) - 0.5 * maha


class TrajectoryCVAE(nn.Module):
    """h_plan (B, Dp), h_sem (B, Ds) -> context h_m; decodes K modes of H bivariate Gaussians each."""

    def __init__(self, config: CVAEConfig, plan_dim: int, semantic_dim: int) -> None:
        super().__init__()
        self.config = config
        ctx, k = config.context_dim, config.modes
        self.fusion = nn.Sequential(
            nn.Linear(plan_dim + semantic_dim, config.fusion_hidden),
            nn.LeakyReLU(),
            nn.Linear(config.fusion_hidden, ctx),
        )
        self.prior = nn.Linear(ctx, k)
        self.recognition = nn.LSTM(2, config.lstm_hidden, batch_first=True, bidirectional=True)
        self.posterior = nn.Linear(ctx + 4 * config.lstm_hidden, k)
        self.decoder_init = nn.Linear(k + ctx, config.decoder_hidden)
        self.decoder = nn.GRUCell(k + ctx + 2, config.decoder_hidden)
        self.mean_head = nn.Linear(config.decoder_hidden, 2)
        self.cov_head = nn.Linear(config.decoder_hidden, 3)

    def context(self, h_plan: torch.Tensor, h_sem: torch.Tensor) -> torch.Tensor:
        return self.fusion(torch.cat([h_plan, h_sem], -1))  # (B, ctx)

    def prior_logits(self, h_m: torch.Tensor) -> torch.Tensor:
        return centre_and_clamp(self.prior(h_m), self.config.logit_clamp)  # (B, K)

    def posterior_logits(self, h_m: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
        _, (h, c) = self.recognition(target)  # h, c: (2, B, lstm_hidden)
        h_y = torch.cat([h[0], h[1], c[0], c[1]], -1)  # (B, 4 * lstm_hidden)
        return centre_and_clamp(self.posterior(torch.cat([h_m, h_y], -1)), self.config.logit_clamp)

    def decode(self, h_m: torch.Tensor) -> Modes:
        """Decode all K modes in parallel: h_m (B, ctx) -> means (B, K, H, 2), covariances (B, K, H, 2, 2)."""
        cfg = self.config
        batch, k = h_m.shape[0], cfg.modes
        z = torch.eye(k, dtype=h_m.dtype, device=h_m.device).expand(batch, k, k)  # (B, K, K)
        zh = torch.cat([z, h_m[:, None].expand(batch, k, h_m.shape[-1])], -1).reshape(batch * k, -1)
        state = self.decoder_init(zh)  # (B*K, hidden)
        previous = zh.new_zeros(batch * k, 2)
        means, covs = [], []
        for _ in range(cfg.horizon):
            state = self.decoder(torch.cat([zh, previous], -1), state)
            mean = self.mean_head(state) + (previous if cfg.increments else 0.0)  # (B*K, 2)
            raw = self.cov_head(state)  # (B*K, 3): sigma_x^2, sigma_xy, sigma_y^2
            var_x = raw[:, 0].clamp(cfg.var_min, cfg.var_max)
            cov_xy = raw[:, 1].clamp(-cfg.cov_abs_max, cfg.cov_abs_max)
            var_y = raw[:, 2].clamp(cfg.var_min, cfg.var_max)
            covs.append(torch.stack([torch.stack([var_x, cov_xy], -1), torch.stack([cov_xy, var_y], -1)], -2))
            means.append(mean)
            previous = mean
        return Modes(
            means=torch.stack(means, 1).view(batch, k, cfg.horizon, 2),
            covariances=torch.stack(covs, 1).view(batch, k, cfg.horizon, 2, 2),
        )


def cvae_loss(
    modes: Modes,
    posterior_logits: torch.Tensor,
    prior_logits: torch.Tensor,
    target: torch.Tensor,
    config: LossConfig,
) -> dict[str, torch.Tensor]:
    """Paper Eq. 1 averaged over the batch; target (B, H, 2). Returns loss and its terms (all scalars)."""
    log_q = F.log_softmax(posterior_logits, -1)  # (B, K)
    log_p = F.log_softmax(prior_logits, -1)  # (B, K)
    log_n = gaussian_log_prob(target[:, None], modes.means, modes.covariances)  # (B, K, H)
    log_lik = torch.logsumexp(log_n + log_q[..., None], dim=1)  # (B, H)
    if config.ll_clamp is not None:
        log_lik = log_lik.clamp(max=config.ll_clamp)
    kl = (log_q.exp() * (log_q - log_p)).sum(-1)  # (B,)
    elbo = log_lik.mean(-1) - kl  # (B,)
    best = posterior_logits.argmax(-1)  # (B,)
    best_mean = modes.means[torch.arange(target.shape[0], device=target.device), best]  # (B, H, 2)
    mse = (best_mean - target).pow(2).sum(-1).mean(-1)  # (B,)
    loss = -elbo + mse if config.mse else -elbo
    return {
        "loss": loss.mean(),
        "log_likelihood": log_lik.mean(),
        "kl": kl.mean(),
        "mse": mse.mean(),
    }
