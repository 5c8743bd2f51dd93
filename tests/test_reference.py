"""The model and the ``reference`` recipe's loss against a vector computed by the authors' own code."""

from __future__ import annotations

import json
import math
from dataclasses import replace as dataclass_replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from tridentnet.models import build_model
from tridentnet.models.cvae import cvae_loss_terms
from tridentnet.models.recipes import recipe_model
from tridentnet.models.reference import from_reference

REFERENCE = Path(__file__).parent / "fixtures" / "reference"


def _reference_weights(seed: int) -> dict[str, torch.Tensor]:
    """The seeded weights the vector was computed with, under their names (README of the fixture)."""
    weights = {}
    for i, entry in enumerate(json.loads((REFERENCE / "state_dict.json").read_text())):
        shape = entry["shape"]
        g = torch.Generator().manual_seed(seed * 1000 + i)
        if len(shape) >= 2:
            field = math.prod(shape[2:]) if len(shape) > 2 else 1
            bound = math.sqrt(6 / (shape[1] * field + shape[0] * field))
            weights[entry["name"]] = (torch.rand(shape, generator=g, dtype=torch.float32) * 2 - 1) * bound
        else:
            weights[entry["name"]] = torch.randn(shape, generator=g, dtype=torch.float32) * 0.05
    return weights


@pytest.fixture(scope="module")
def vector() -> dict[str, np.ndarray]:
    with np.load(REFERENCE / "vector-1.npz") as data:
        return dict(data)


@pytest.fixture(scope="module")
def outputs(vector: dict[str, np.ndarray], reference_threads: None) -> dict[str, object]:
    config = recipe_model("reference")
    net = build_model(config).eval()
    net.load_state_dict(from_reference(_reference_weights(int(vector["seed"]))))
    enc = net.semantic_encoder.encoder
    with torch.no_grad():  # fed their encoder input and plan directly (their resize is theirs)
        h_sem = F.leaky_relu(enc.fc(enc.convs(torch.from_numpy(vector["semantic_input"])).flatten(1)))
        h_m = net.cvae.context(net.plan_encoder(torch.from_numpy(vector["plan"])), h_sem)
        modes = net.cvae.decode(h_m)
        target = torch.from_numpy(vector["trajectory"])
        posterior, prior = net.cvae.posterior_logits(h_m, target), net.cvae.prior_logits(h_m)
        train = cvae_loss_terms(modes, posterior, prior, target, config.loss)
        evaluation = cvae_loss_terms(modes, posterior, prior, target, config.loss, weights="prior")
    return {"h_m": h_m, "modes": modes, "prior": prior.softmax(-1), "train": train, "eval": evaluation}


def test_forward_matches_the_reference(outputs: dict, vector: dict[str, np.ndarray]) -> None:
    np.testing.assert_allclose(outputs["h_m"].numpy(), vector["h_m"], atol=1e-4)
    np.testing.assert_allclose(outputs["prior"].numpy(), vector["prior_probs"], atol=1e-5)
    np.testing.assert_allclose(outputs["modes"].means.numpy(), vector["mu"], atol=1e-4)
    np.testing.assert_allclose(outputs["modes"].covariances.numpy(), vector["cov"], atol=1e-5)
    assert (outputs["prior"].argmax(-1).numpy() == vector["argmax_mode"]).all()


def test_reference_recipe_loss_matches_the_authors_terms(outputs: dict, vector: dict[str, np.ndarray]) -> None:
    # relative 1e-5: the terms are sums of hundreds of float32 squared metres
    for ours, theirs in (("loss", "loss"), ("log_likelihood", "ll"), ("kl", "kl"), ("mse", "mse")):
        np.testing.assert_allclose(outputs["train"][ours].numpy(), vector[f"train_{theirs}"], rtol=1e-5, atol=1e-5)
    for ours, theirs in (("loss", "loss"), ("log_likelihood", "ll"), ("mse", "mse")):
        np.testing.assert_allclose(outputs["eval"][ours].numpy(), vector[f"eval_{theirs}"], rtol=1e-5, atol=1e-5)



def grad_of(t: torch.Tensor) -> torch.Tensor:
    """``t.grad`` after a backward pass (None before one)."""
    assert t.grad is not None
    return t.grad

def _naive_loss(mu: Any, cov: Any, post_logits: Any, prior_logits: Any, y: Any, clamp: float, mse_mean: bool,
                winner_takes_all: bool = False, posterior_ce: bool = False) -> tuple[Any, Any, Any, Any]:
    """Eq. 1 for one sample, from the definition, in float64 loops: mu (K,H,2), cov (K,H,2,2), y (H,2).
    winner_takes_all: the MSE of the mode whose mean squared distance to y is smallest, plus -log p(that mode | m);
    posterior_ce (with it, the default recipe): plus -log q(that mode | m, y)."""
    def log_softmax(x: Any) -> Any:
        x = x - x.max()
        return x - math.log(sum(math.exp(v) for v in x))

    log_q, log_p = log_softmax(post_logits), log_softmax(prior_logits)
    k_modes, horizon = mu.shape[:2]
    ll = 0.0
    for t in range(horizon):
        terms = []
        for k in range(k_modes):
            d = y[t] - mu[k, t]
            inv = np.linalg.inv(cov[k, t])
            log_n = -math.log(2 * math.pi) - 0.5 * math.log(np.linalg.det(cov[k, t])) - 0.5 * d @ inv @ d
            terms.append(log_n + log_q[k])
        m = max(terms)
        ll += min(m + math.log(sum(math.exp(v - m) for v in terms)), clamp)
    ll /= horizon
    kl = sum(math.exp(log_q[k]) * (log_q[k] - log_p[k]) for k in range(k_modes))
    if winner_takes_all:
        dists = [sum(((mu[k, t] - y[t]) ** 2).sum() for t in range(horizon)) for k in range(k_modes)]
        best = min(range(k_modes), key=lambda k: dists[k])
    else:
        best = int(np.argmax(post_logits))
    err = ((mu[best] - y) ** 2)
    mse = err.mean() if mse_mean else err.sum(-1).mean()
    prior_ce = -log_p[best] if winner_takes_all else 0.0
    posterior_ce_term = -log_q[best] if posterior_ce else 0.0
    return -(ll - kl) + mse + prior_ce + posterior_ce_term, ll, kl, mse


@pytest.mark.parametrize("mse_mean,wta,post_ce", [(True, False, False), (False, False, False), (True, True, False),
                                                  (True, True, True)])
def test_loss_matches_a_naive_loop(mse_mean: bool, wta: bool, post_ce: bool) -> None:
    """The paper's loss in both MSE normalisations, winner-takes-all with the prior's CE, and the default recipe's
    (winner-takes-all, prior and posterior CE 1)."""
    from tridentnet.models.config import LossConfig
    from tridentnet.models.cvae import Modes

    rng = np.random.default_rng(0)
    b, k, h = 4, 12, 10
    mu = rng.normal(0, 3, (b, k, h, 2))
    a = rng.uniform(0.2, 1.0, (b, k, h, 2))
    c = rng.uniform(-0.1, 0.1, (b, k, h))
    cov = np.zeros((b, k, h, 2, 2))
    cov[..., 0, 0], cov[..., 1, 1], cov[..., 0, 1], cov[..., 1, 0] = a[..., 0], a[..., 1], c, c
    post, prior, y = rng.normal(0, 1, (b, k)), rng.normal(0, 1, (b, k)), rng.normal(0, 3, (b, h, 2))
    config = LossConfig(ll_clamp=-1.5, mse_reduction="mean" if mse_mean else "sum_xy",
                        mse_mode="closest" if wta else "posterior", prior_ce_weight=1.0 if wta else 0.0,
                        posterior_ce_weight=1.0 if post_ce else 0.0)
    t = lambda x: torch.from_numpy(x)  # noqa: E731
    got = cvae_loss_terms(Modes(t(mu), t(cov)), t(post), t(prior), t(y), config)
    for i in range(b):
        loss, ll, kl, mse = _naive_loss(mu[i], cov[i], post[i], prior[i], y[i], -1.5, mse_mean, wta, post_ce)
        assert got["loss"][i].item() == pytest.approx(loss, rel=1e-9)
        assert got["log_likelihood"][i].item() == pytest.approx(ll, rel=1e-9)
        assert got["kl"][i].item() == pytest.approx(kl, rel=1e-9)
        assert got["mse"][i].item() == pytest.approx(mse, rel=1e-9)
    # swapped roles give other numbers: the loop above would catch prior/posterior or KL(p||q) swaps
    swapped = cvae_loss_terms(Modes(t(mu), t(cov)), t(prior), t(post), t(y), config)
    assert not torch.allclose(swapped["kl"], got["kl"]) and not torch.allclose(swapped["loss"], got["loss"])


def test_prior_cross_entropy_teaches_the_closest_mode() -> None:
    """--prior-ce: the loss adds w * -log p(z*|m) for z* the mode nearest the truth (worked by hand here)."""
    import math

    from tridentnet.models.config import LossConfig
    from tridentnet.models.cvae import Modes

    means = torch.zeros(1, 3, 2, 2, dtype=torch.float64)
    means[0, 1] = 5.0  # mode 1 ends at the truth (5, 5); modes 0 and 2 sit at the origin
    cov = torch.eye(2, dtype=torch.float64).expand(1, 3, 2, 2, 2).clone()
    target = torch.full((1, 2, 2), 5.0, dtype=torch.float64)
    prior = torch.tensor([[2.0, 0.0, 0.0]], dtype=torch.float64)
    post = torch.zeros(1, 3, dtype=torch.float64)
    base = cvae_loss_terms(Modes(means, cov), post, prior, target, LossConfig(mse_mode="closest"))
    got = cvae_loss_terms(Modes(means, cov), post, prior, target, LossConfig(mse_mode="closest", prior_ce_weight=0.5))
    want = -(0.0 - math.log(math.exp(2.0) + 2.0))  # -log softmax(prior)[1]
    assert got["prior_ce"][0].item() == pytest.approx(want, rel=1e-12)
    assert got["loss"][0].item() == pytest.approx(base["loss"][0].item() + 0.5 * want, rel=1e-12)
    assert base["mse"][0].item() == 0.0  # the closest mode is the one the MSE trains


def test_both_mse_modes_add_the_posterior_and_the_closest_terms() -> None:
    """--mse-mode both: the MSE of q's arg-max mode plus that of the mode nearest the truth (worked by hand)."""
    from tridentnet.models.config import LossConfig
    from tridentnet.models.cvae import Modes

    means = torch.zeros(1, 3, 2, 2, dtype=torch.float64)
    means[0, 1] = 4.0  # mode 1 is nearest the truth (5, 5): 1 m off in x and y at both waypoints
    cov = torch.eye(2, dtype=torch.float64).expand(1, 3, 2, 2, 2).clone()
    target = torch.full((1, 2, 2), 5.0, dtype=torch.float64)
    post = torch.tensor([[0.0, 0.0, 3.0]], dtype=torch.float64)  # q's arg-max: mode 2, at the origin (25 off)
    prior = torch.zeros(1, 3, dtype=torch.float64)
    got = cvae_loss_terms(Modes(means, cov), post, prior, target, LossConfig(mse_mode="both"))
    assert got["mse"][0].item() == pytest.approx(25.0 + 1.0, rel=1e-12)  # mean reduction over H x 2
    summed = cvae_loss_terms(Modes(means, cov), post, prior, target,
                             LossConfig(mse_mode="both", mse_reduction="sum_xy"))
    assert summed["mse"][0].item() == pytest.approx(50.0 + 2.0, rel=1e-12)


def test_evolving_winner_takes_all_trains_the_k_nearest_modes() -> None:
    """--wta-top-k: while k > 1 the MSE is the sum over the k modes nearest the truth (worked by hand); the
    prior's cross-entropy still names the single nearest."""
    from tridentnet.models.config import LossConfig
    from tridentnet.models.cvae import Modes

    means = torch.zeros(1, 4, 2, 2, dtype=torch.float64)
    means[0, 0], means[0, 1], means[0, 3] = 1.0, 4.0, 2.0  # off the truth (5, 5) by 4, 1, 5 and 3 m in x and y
    cov = torch.eye(2, dtype=torch.float64).expand(1, 4, 2, 2, 2).clone()
    target = torch.full((1, 2, 2), 5.0, dtype=torch.float64)
    logits = torch.zeros(1, 4, dtype=torch.float64)
    config = LossConfig(mse_mode="closest", prior_ce_weight=1.0)
    one = cvae_loss_terms(Modes(means, cov), logits, logits, target, config)
    two = cvae_loss_terms(Modes(means, cov), logits, logits, target, config, top_k=2)
    three = cvae_loss_terms(Modes(means, cov), logits, logits, target, config, top_k=3)
    assert one["mse"][0].item() == pytest.approx(1.0, rel=1e-12)  # mode 1 alone
    assert two["mse"][0].item() == pytest.approx(1.0 + 9.0, rel=1e-12)  # modes 1 and 3
    assert three["mse"][0].item() == pytest.approx(1.0 + 9.0 + 16.0, rel=1e-12)  # modes 1, 3 and 0
    assert two["prior_ce"][0].item() == one["prior_ce"][0].item()


def test_closest_only_likelihood_trains_only_the_winning_mode() -> None:
    """--ll-modes closest: the same loss value, but the mixture's gradient reaches only the nearest mode's mean,
    and there it is the responsibility-weighted Gaussian score r * Sigma^-1 (y - mu) / H (worked by hand)."""
    from tridentnet.models.config import LossConfig
    from tridentnet.models.cvae import Modes

    means = torch.zeros(1, 3, 1, 2, dtype=torch.float64)
    means[0, 1, 0] = torch.tensor([4.0, 5.0])  # mode 1 nearest the truth (5, 5); mode 0 at the origin
    means[0, 2, 0] = torch.tensor([1.0, 0.0])
    cov = torch.eye(2, dtype=torch.float64).expand(1, 3, 1, 2, 2).clone()
    target = torch.full((1, 1, 2), 5.0, dtype=torch.float64)
    logits = torch.zeros(1, 3, dtype=torch.float64)
    config = LossConfig(ll_clamp=None, mse=False)
    results = {}
    for modes in ("all", "closest"):
        mu = means.clone().requires_grad_(True)
        terms = cvae_loss_terms(Modes(mu, cov), logits, logits, target, dataclass_replace(config, ll_modes=modes))
        terms["log_likelihood"][0].backward()
        results[modes] = (terms["log_likelihood"][0].item(), grad_of(mu)[0, :, 0])
    assert results["closest"][0] == pytest.approx(results["all"][0], rel=1e-12)
    # squared distances to the truth: 50, 1, 41; each weight 1/3, unit covariances
    dist2 = [50.0, 1.0, 41.0]
    r1 = math.exp(-0.5 * dist2[1]) / sum(math.exp(-0.5 * d) for d in dist2)
    grad = results["closest"][1]
    assert grad[1].tolist() == pytest.approx([r1 * 1.0, r1 * 0.0], rel=1e-12)  # r * (y - mu)
    assert grad[0].abs().max().item() == 0.0 and grad[2].abs().max().item() == 0.0
    assert results["all"][1][2].abs().max().item() > 0.0  # the paper's mixture does pull the losing modes
    # the training schedule's per-step override (--ll-closest-from) is the same cut on an "all" config
    mu = means.clone().requires_grad_(True)
    cvae_loss_terms(Modes(mu, cov), logits, logits, target, config, ll_pull=0.0)["log_likelihood"][0].backward()
    assert torch.equal(grad_of(mu)[0, :, 0], grad)
    # halfway through a --ll-closest-ramp fade: the winner's full score, each loser's r_k * (y - mu_k) halved
    mu = means.clone().requires_grad_(True)
    half = cvae_loss_terms(Modes(mu, cov), logits, logits, target, config, ll_pull=0.5)
    half["log_likelihood"][0].backward()
    assert half["log_likelihood"][0].item() == pytest.approx(results["all"][0], rel=1e-12)
    r = [math.exp(-0.5 * d) / sum(math.exp(-0.5 * e) for e in dist2) for d in dist2]
    assert grad_of(mu)[0, 1, 0].tolist() == pytest.approx(grad[1].tolist(), rel=1e-12)
    assert grad_of(mu)[0, 0, 0].tolist() == pytest.approx([0.5 * r[0] * 5.0, 0.5 * r[0] * 5.0], rel=1e-12)
    assert grad_of(mu)[0, 2, 0].tolist() == pytest.approx([0.5 * r[2] * 4.0, 0.5 * r[2] * 5.0], rel=1e-12)
    # --ll-pull-floor 0.5 alone: the same half share at every step, from the config without a schedule
    mu_floor = means.clone().requires_grad_(True)
    floor = cvae_loss_terms(Modes(mu_floor, cov), logits, logits, target,
                            dataclass_replace(config, ll_modes="closest", ll_pull_floor=0.5))
    floor["log_likelihood"][0].backward()
    assert torch.equal(grad_of(mu_floor), grad_of(mu))

