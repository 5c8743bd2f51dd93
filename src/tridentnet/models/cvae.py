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


def centre_and_bound(logits: torch.Tensor, limit: float, soft: bool) -> torch.Tensor:
    """Mean-centred logits bounded to +-limit: (B, K) -> (B, K). Hard: clamped (the reference; no gradient
    beyond the bound). Soft: limit * tanh(x / limit), equal to x near 0 and never flat."""
    centred = logits - logits.mean(-1, keepdim=True)
    return limit * torch.tanh(centred / limit) if soft else centred.clamp(-limit, limit)


def bound(raw: torch.Tensor, low: float, high: float, soft: bool) -> torch.Tensor:
    """raw into [low, high]: clamped (hard) or low + (high - low) * sigmoid(raw) (soft)."""
    return low + (high - low) * torch.sigmoid(raw) if soft else raw.clamp(low, high)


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
        cfg = self.config
        return centre_and_bound(self.prior(h_m), cfg.logit_clamp, cfg.bounds == "soft")  # (B, K)

    def posterior_logits(self, h_m: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
        _, (h, c) = self.recognition(target)  # h, c: (2, B, lstm_hidden)
        h_y = torch.cat([h[0], h[1], c[0], c[1]], -1)  # (B, 4 * lstm_hidden)
        cfg = self.config
        return centre_and_bound(self.posterior(torch.cat([h_m, h_y], -1)), cfg.logit_clamp, cfg.bounds == "soft")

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
            soft = cfg.bounds == "soft"
            var_x = bound(raw[:, 0], cfg.var_min, cfg.var_max, soft)
            cov_xy = bound(raw[:, 1], -cfg.cov_abs_max, cfg.cov_abs_max, soft)
            var_y = bound(raw[:, 2], cfg.var_min, cfg.var_max, soft)
            covs.append(torch.stack([torch.stack([var_x, cov_xy], -1), torch.stack([cov_xy, var_y], -1)], -2))
            means.append(mean)
            previous = mean
        return Modes(
            means=torch.stack(means, 1).view(batch, k, cfg.horizon, 2),
            covariances=torch.stack(covs, 1).view(batch, k, cfg.horizon, 2, 2),
        )


def cvae_loss_terms(
    modes: Modes,
    posterior_logits: torch.Tensor,
    prior_logits: torch.Tensor,
    target: torch.Tensor,
    config: LossConfig,
    weights: str = "posterior",
) -> dict[str, torch.Tensor]:
    """Paper Eq. 1 per sample; target (B, H, 2). Returns loss, log_likelihood, kl, mse, each (B,).

    ``weights="posterior"`` (training): the mixture is weighted by q(z|m,y) and the MSE taken on q's arg-max
    mode. ``"prior"`` (the reference's evaluation loss): both use p(z|m) instead; the KL term is KL(q || p) in
    either case.
    """
    log_q = F.log_softmax(posterior_logits, -1)  # (B, K)
    log_p = F.log_softmax(prior_logits, -1)  # (B, K)
    log_w = log_q if weights == "posterior" else log_p
    log_n = gaussian_log_prob(target[:, None], modes.means, modes.covariances)  # (B, K, H)
    log_lik = torch.logsumexp(log_n + log_w[..., None], dim=1)  # (B, H)
    if config.ll_clamp is not None:
        log_lik = log_lik.clamp(max=config.ll_clamp)
    kl = (log_q.exp() * (log_q - log_p)).sum(-1)  # (B,) KL(q || p)
    elbo = log_lik.mean(-1) - config.kl_weight * kl  # (B,)
    closest = (modes.means - target[:, None]).pow(2).sum(-1).mean(-1).argmin(-1)  # (B,)
    best = closest if config.mse_mode == "closest" else log_w.argmax(-1)  # (B,)
    best_mean = modes.means[torch.arange(target.shape[0], device=target.device), best]  # (B, H, 2)
    squared = (best_mean - target).pow(2)  # (B, H, 2)
    mse = squared.mean((-2, -1)) if config.mse_reduction == "mean" else squared.sum(-1).mean(-1)  # (B,)
    loss = -elbo + mse if config.mse else -elbo
    terms = {"loss": loss, "log_likelihood": log_lik.mean(-1), "kl": kl, "mse": mse}
    if config.posterior_ce_weight > 0:
        terms["posterior_ce"] = F.cross_entropy(posterior_logits, closest, reduction="none")  # (B,)
        terms["loss"] = loss + config.posterior_ce_weight * terms["posterior_ce"]
    return terms


def cvae_loss(
    modes: Modes,
    posterior_logits: torch.Tensor,
    prior_logits: torch.Tensor,
    target: torch.Tensor,
    config: LossConfig,
) -> dict[str, torch.Tensor]:
    """Paper Eq. 1 averaged over the batch: loss and its terms, all scalars."""
    terms = cvae_loss_terms(modes, posterior_logits, prior_logits, target, config)
    return {name: value.mean() for name, value in terms.items()}
