"""The models: exact parameter counts, output shapes, the loss and its switches, batch independence."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest
import torch

from tridentnet.metrics.functional import gaussian_log_prob
from tridentnet.models import ModelConfig, build_model, count_parameters
from tridentnet.models.config import CVAEConfig, LossConfig
from tridentnet.models.io import load_model, save_model


def make_batch(batch: int = 3, horizon: int = 10, seed: int = 0) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    return {
        "semantic": torch.randint(0, 6, (batch, 400, 400), generator=g, dtype=torch.uint8),
        "plan": torch.randn(batch, 40, 3, generator=g) * 10,
        "raster": torch.randint(0, 256, (batch, 3, 200, 200), generator=g, dtype=torch.uint8),
        "target": torch.cumsum(torch.rand(batch, horizon, 2, generator=g) * 3, 1),
    }


def test_default_parameter_counts_are_the_papers() -> None:
    assert count_parameters(build_model(ModelConfig(model="tridentnet_v2"))) == 11_482_193
    assert count_parameters(build_model(ModelConfig(model="tridentnet"))) == 16_771_837
    for variant in ("pf", "stpf", "stcpf"):  # variants change the data, not the network
        assert count_parameters(build_model(ModelConfig(variant=variant))) == 11_482_193


@pytest.mark.parametrize("name", ["tridentnet_v2", "tridentnet"])
def test_generate_shapes_and_probabilities(name: str) -> None:
    torch.manual_seed(0)
    model = build_model(ModelConfig(model=name)).eval()  # type: ignore[arg-type]
    gen = model.generate(make_batch(4))
    assert gen.means.shape == (4, 12, 10, 2)
    assert gen.covariances.shape == (4, 12, 10, 2, 2)
    assert gen.probabilities.shape == (4, 12)
    assert gen.trajectory.shape == (4, 10, 2)
    torch.testing.assert_close(gen.probabilities.sum(-1), torch.ones(4))
    best = gen.probabilities.argmax(-1)
    torch.testing.assert_close(gen.trajectory, gen.means[torch.arange(4), best])
    cov = gen.covariances
    assert torch.all(cov[..., 0, 0] >= 0.2) and torch.all(cov[..., 1, 1] <= 1.0)
    torch.testing.assert_close(cov[..., 0, 1], cov[..., 1, 0])
    assert torch.all(torch.linalg.det(cov) > 0)


def test_samples_do_not_interact() -> None:
    """Each sample's output depends on that sample alone: batched code with no mixing across the batch."""
    torch.manual_seed(0)
    model = build_model(ModelConfig()).eval()
    batch = make_batch(5)
    together = model.generate(batch)
    alone = model.generate({k: v[2:3] for k, v in batch.items()})
    torch.testing.assert_close(together.means[2:3], alone.means, atol=1e-4, rtol=1e-4)
    torch.testing.assert_close(together.probabilities[2:3], alone.probabilities, atol=1e-5, rtol=1e-5)


def test_gaussian_log_prob_matches_torch_distributions() -> None:
    g = torch.Generator().manual_seed(1)
    mean, y = torch.randn(50, 2, generator=g), torch.randn(50, 2, generator=g)
    a, c = torch.rand(50, generator=g) * 0.8 + 0.2, torch.rand(50, generator=g) * 0.8 + 0.2
    b = (torch.rand(50, generator=g) - 0.5) * 0.2
    cov = torch.stack([torch.stack([a, b], -1), torch.stack([b, c], -1)], -2)
    want = torch.distributions.MultivariateNormal(mean, covariance_matrix=cov).log_prob(y)
    torch.testing.assert_close(gaussian_log_prob(y, mean, cov), want)


def test_loss_terms_and_switches() -> None:
    torch.manual_seed(0)
    batch = make_batch(3)
    full = build_model(ModelConfig())
    out = full(batch)  # in training mode: the loss terms, and the diagnostics the step log keeps
    assert {k for k in out if not k.startswith("diag_")} == {"loss", "log_likelihood", "kl", "mse"}
    assert set(full.eval()(batch)) == {"loss", "log_likelihood", "kl", "mse"}
    full.train()
    assert out["kl"] >= 0
    assert out["log_likelihood"] <= 6.0 + 1e-6  # clamped per waypoint
    torch.testing.assert_close(out["loss"], -(out["log_likelihood"] - out["kl"]) + out["mse"])
    no_mse = build_model(ModelConfig(loss=LossConfig(mse=False)))
    no_mse.load_state_dict(full.state_dict())
    out2 = no_mse(batch)
    torch.testing.assert_close(out2["loss"], -(out2["log_likelihood"] - out2["kl"]))
    out["loss"].backward()
    grads = [p.grad for n, p in full.named_parameters() if not n.startswith("cvae.recognition")]
    assert all(g is not None for g in grads)


def test_ll_clamp_binds_on_a_perfect_fit() -> None:
    """With the target at every mode's mean and the smallest variances, log N = -log(2 pi) - 0.5 log 0.04
    = -0.228 (the most it can be: the default clamp at 6 never binds with variances >= 0.2). A clamp
    below that must bind; no clamp must leave it."""
    from tridentnet.models.cvae import Modes, cvae_loss

    target = torch.zeros(1, 10, 2)
    cov = torch.eye(2).mul(0.2).expand(1, 12, 10, 2, 2)
    modes = Modes(means=torch.zeros(1, 12, 10, 2), covariances=cov)
    logits = torch.zeros(1, 12)
    exact = -math.log(2 * math.pi) - 0.5 * math.log(0.04)
    out = cvae_loss(modes, logits, logits, target, LossConfig(ll_clamp=None))
    assert abs(float(out["log_likelihood"]) - exact) < 1e-5
    out = cvae_loss(modes, logits, logits, target, LossConfig(ll_clamp=-1.0))
    assert abs(float(out["log_likelihood"]) + 1.0) < 1e-6


def test_horizon_is_configuration(tmp_path) -> None:  # type: ignore[no-untyped-def]
    config = ModelConfig(cvae=CVAEConfig(horizon=7, modes=5))
    model = build_model(config)
    gen = model.generate(make_batch(2, horizon=7))
    assert gen.means.shape == (2, 5, 7, 2)
    save_model(model, tmp_path / "m.safetensors")
    again = load_model(tmp_path / "m.safetensors")
    assert again.config == config
    torch.testing.assert_close(again.generate(make_batch(2, horizon=7)).means, gen.means)


def test_soft_bounds_keep_a_gradient_where_the_reference_clamps() -> None:
    from tridentnet.models.cvae import bound, centre_and_bound

    logits = torch.tensor([[8.0, -8.0, 0.5, 0.0]], requires_grad=True)
    for soft, zero_grad in ((False, True), (True, False)):
        out = centre_and_bound(logits, 2.5, soft)
        assert out.abs().max() <= 2.5 + 1e-6
        (grad,) = torch.autograd.grad(out[0, 0], logits)
        assert (grad[0, 0] == 0).item() is zero_grad  # the clamp is flat at +8; tanh is not
    small = torch.tensor([[0.3, -0.3]])
    assert torch.allclose(centre_and_bound(small, 2.5, True), small, atol=2e-3)  # ~identity near 0
    raw = torch.tensor([-6.0, 0.0, 6.0], requires_grad=True)
    for soft in (False, True):
        var = bound(raw, 0.2, 1.0, soft)
        assert ((var >= 0.2) & (var <= 1.0)).all()
        (grad,) = torch.autograd.grad(var.sum(), raw)
        assert (grad > 0).all() if soft else grad[0] == 0 and grad[2] == 0


def test_recipes_differ_only_where_documented() -> None:
    from tridentnet.models.recipes import recipe_model, recipe_part
    from tridentnet.training.config import AugmentConfig, OptimConfig

    ref, default = recipe_model("reference"), recipe_model("default")
    assert (ref.cvae.bounds, ref.graph.position_scale, ref.loss.mse_reduction) == ("hard", 1.0, "mean")
    assert (default.cvae.bounds, default.graph.position_scale) == ("soft", 10.0)
    assert (ref.cvae.fusion_norm, default.cvae.fusion_norm) == (False, True)
    assert (ref.loss.mse_mode, ref.loss.prior_ce_weight, ref.selection) == ("posterior", 0.0, "prior")
    assert (default.loss.mse_mode, default.loss.prior_ce_weight, default.selection) == ("closest", 1.0, "drivable")
    assert (ref.loss.posterior_ce_weight, default.loss.posterior_ce_weight) == (0.0, 1.0)
    assert (ref.loss.ll_modes, default.loss.ll_modes, default.loss.ll_pull_floor) == ("all", "closest", 0.9)
    assert (recipe_part("reference", "optim", OptimConfig()).grad_clip,
            recipe_part("default", "optim", OptimConfig()).grad_clip) == (0.0, 10.0)
    assert ref.recipe == "reference" and default.recipe == "default"
    assert (recipe_part("reference", "augment", AugmentConfig()).rotation_deg,
            recipe_part("default", "augment", AugmentConfig()).rotation_deg) == (0.0, 3.0)
    assert count_parameters(build_model(ref)) == count_parameters(build_model(default)) == 11482193


def test_a_saved_recipe_name_gives_its_base_recipes_training_settings(monkeypatch: pytest.MonkeyPatch) -> None:
    """train(optim=None, augment=None) trains as the model's recipe says: the base recipe of an ablation name, the
    authors' settings for a hand-made config."""
    from tridentnet.models import recipes
    from tridentnet.training.config import AugmentConfig, OptimConfig, recipe_augment, recipe_optim

    monkeypatch.setitem(recipes.RECIPES, "turned", {**recipes.RECIPES["default"], "augment": {"rotation_deg": 4.0}})
    assert recipe_augment("turned") == AugmentConfig(rotation_deg=4.0)
    assert recipe_augment("turned+loss.kl_weight=0.3") == AugmentConfig(rotation_deg=4.0)
    assert recipe_augment("custom") == AugmentConfig()
    assert recipe_augment("reference") == AugmentConfig()
    assert recipe_optim("default+dropout=0.3") == OptimConfig(schedule="cosine", grad_clip=10.0)  # an older name
    assert recipe_optim("custom") == recipe_optim("reference") == OptimConfig()
    assert recipes.recipe_length("default") == (None, 4900) and recipes.recipe_length("reference") == (35, None)


def test_offroad_penalty_is_the_depth_inside_sidewalk() -> None:
    from tridentnet.models.offroad import offroad_field, offroad_penalty

    size, r = 400, 0.2
    semantic = torch.ones(1, size, size, dtype=torch.uint8)  # road ...
    semantic[0, :, : size // 2] = 4  # ... with sidewalk on the left half (cols < 200: y > 0)
    field = offroad_field(semantic, r)
    means = torch.tensor([[[[10.0, 5.0]], [[10.0, -5.0]], [[10.0, 2.0]]]], requires_grad=True)  # (1, 3, 1, 2)
    depth = torch.stack([offroad_penalty(means[:, k:k + 1], field, r) for k in range(3)], -1)[0]
    # by hand: 5 m and 2 m into the sidewalk (to its edge at y = 0, give or take a pixel), 0 on the road
    assert depth[0].item() == pytest.approx(5.0, abs=0.25) and depth[2].item() == pytest.approx(2.0, abs=0.25)
    assert depth[1].item() == 0.0
    (grad,) = torch.autograd.grad(offroad_penalty(means, field, r).sum(), means)
    assert grad[0, 0, 0, 1] > 0 and grad[0, 1, 0].abs().sum() == 0  # pushes the sidewalk point back to the road
    far = torch.tensor([[[[100.0, 100.0]]]])  # outside the crop: no cost, as in DAC
    assert offroad_penalty(far, field, r).item() == 0.0


def test_offroad_margin_charges_the_road_beside_the_kerb() -> None:
    from tridentnet.models.offroad import offroad_field, offroad_penalty

    size, r, margin = 400, 0.2, 1.0
    semantic = torch.ones(1, size, size, dtype=torch.uint8)
    semantic[0, :, : size // 2] = 5  # vegetation for y > 0 (the kerb at y = 0)
    field = offroad_field(semantic, r, margin)
    means = torch.tensor([[[[10.0, -0.5]], [[10.0, -2.0]], [[10.0, 2.0]]]], requires_grad=True)  # (1, 3, 1, 2)
    cost = torch.stack([offroad_penalty(means[:, k:k + 1], field, r) for k in range(3)], -1)[0]
    # by hand: 0.5 m from the kerb on the road costs 1 - 0.5; 2 m away nothing; 2 m into vegetation 2 + 1
    assert cost[0].item() == pytest.approx(0.5, abs=0.25) and cost[1].item() == 0.0
    assert cost[2].item() == pytest.approx(3.0, abs=0.25)
    (grad,) = torch.autograd.grad(offroad_penalty(means[:, :1], field, r).sum(), means)
    assert grad[0, 0, 0, 1] > 0  # descending the cost moves the road point away from the kerb (towards -y)
    torch.testing.assert_close(offroad_field(semantic, r, 0.0), offroad_field(semantic, r))  # margin 0: depth only


def test_block_table_preprocessing_equals_colours_area_resize_and_normalisation() -> None:
    """The 2 x 2 lookup table against the three steps written out in NumPy from their definitions."""
    from tridentnet.models.networks import SemanticEncoder
    from tridentnet.semantic import PALETTE

    encoder = SemanticEncoder(ModelConfig())
    assert encoder.blocks.shape == (6 ** 4, 3)
    ids = np.random.default_rng(0).integers(0, 6, (2, 400, 400)).astype(np.uint8)
    rgb = PALETTE[ids].astype(np.float64) / 255.0  # (B, 400, 400, 3)
    area = rgb.reshape(2, 200, 2, 200, 2, 3).mean((2, 4))  # (B, 200, 200, 3)
    want = ((area - 0.5) - np.array([0.485, 0.456, 0.406])) / np.array([0.229, 0.224, 0.225])
    got = encoder.preprocess(torch.from_numpy(ids)).permute(0, 2, 3, 1).numpy()
    np.testing.assert_allclose(got, want, atol=1e-5)


def test_decoder_equals_a_grucell_loop_on_the_concatenated_input() -> None:
    """The decoder's precomputed input gates against nn.GRUCell / the Linear heads step by step."""
    torch.manual_seed(0)
    net = build_model(ModelConfig()).eval()
    cvae = net.cvae
    h_m = torch.randn(3, cvae.config.context_dim)
    with torch.no_grad():
        got = cvae.decode(h_m)
        k = cvae.config.modes
        zh = torch.cat([torch.eye(k).expand(3, k, k), h_m[:, None].expand(3, k, h_m.shape[-1])], -1).reshape(3 * k, -1)
        state, previous, means = cvae.decoder_init(zh), torch.zeros(3 * k, 2), []
        for _ in range(cvae.config.horizon):
            state = cvae.decoder(torch.cat([zh, previous], -1), state)
            previous = cvae.mean_head(state)
            means.append(previous)
    want = torch.stack(means, 1).view(3, k, cvae.config.horizon, 2)
    torch.testing.assert_close(got.means, want, atol=1e-5, rtol=1e-5)


def test_dropout_acts_in_training_only_and_adds_no_weights() -> None:
    """Dropout on the conv features and the fusion input: the same weights (names, shapes) as without it, the
    same outputs in eval mode, and in training mode dropped units (the loss changes from draw to draw)."""
    import dataclasses

    plain = ModelConfig()
    dropped = dataclasses.replace(plain, semantic=dataclasses.replace(plain.semantic, dropout=0.5),
                                  cvae=dataclasses.replace(plain.cvae, dropout=0.5))
    torch.manual_seed(0)
    a = build_model(plain)
    b = build_model(dropped)
    b.load_state_dict(a.state_dict())  # strict: the same parameter names and shapes
    batch = make_batch(3)
    a.eval(), b.eval()
    torch.testing.assert_close(a.generate(batch).means, b.generate(batch).means, atol=0.0, rtol=0.0)
    b.train()
    torch.manual_seed(1)
    first = b(batch)["loss"]
    second = b(batch)["loss"]
    assert not torch.equal(first, second)
    a.train()
    assert torch.equal(a(batch)["loss"], a(batch)["loss"])  # without dropout the training loss is deterministic


def test_the_conv_stacks_train_channels_last_with_the_values_of_a_plain_nchw_stack() -> None:
    """While training, the raster reaches the first conv channels-last (its faster layout for oneDNN); its
    embedding and weight gradients equal those of a plain NCHW run of the same layers, written out here."""
    import dataclasses

    import torch.nn.functional as F

    config = dataclasses.replace(ModelConfig(), model="tridentnet")
    torch.manual_seed(0)
    encoder: Any = build_model(config).plan_encoder.train()  # the raster encoder's layers, read one by one
    seen: list[bool] = []
    encoder.convs[0].register_forward_pre_hook(
        lambda _, args: seen.append(args[0].is_contiguous(memory_format=torch.channels_last)))
    raster = torch.randint(0, 256, (4, 3, config.raster_size, config.raster_size), dtype=torch.uint8)
    got = encoder(raster)  # (4, out_dim)
    got.square().sum().backward()
    got_grads = [p.grad.clone() for p in encoder.parameters()]
    encoder.zero_grad()
    x = encoder.normalise(raster).contiguous()  # the reference: NCHW throughout, layer by layer
    for layer in encoder.convs:
        x = F.conv2d(x, layer.weight, layer.bias, stride=layer.stride) if isinstance(layer, torch.nn.Conv2d) \
            else F.leaky_relu(x)
    want = F.leaky_relu(F.linear(x.flatten(1), encoder.fc.weight, encoder.fc.bias))
    want.square().sum().backward()
    assert seen == [True]
    torch.testing.assert_close(got, want, rtol=1e-5, atol=1e-5)
    for got_grad, p in zip(got_grads, encoder.parameters(), strict=True):
        torch.testing.assert_close(got_grad, p.grad, rtol=1e-4, atol=1e-4)
    encoder.eval()
    encoder(raster)
    assert seen == [True, False]  # inference keeps the layout it is given


def test_the_transformer_plan_encoders_block_is_torchs_multihead_attention() -> None:
    """One AttentionBlock equals the same pre-norm block built from torch's nn.MultiheadAttention with the block's
    weights copied in, empty slots as its key_padding_mask (an implementation this code does not share)."""
    from torch import nn

    from tridentnet.models.encoders import AttentionBlock

    torch.manual_seed(0)
    block = AttentionBlock(32, 4).eval()
    mha = nn.MultiheadAttention(32, 4, batch_first=True).eval()
    with torch.no_grad():
        mha.in_proj_weight.copy_(block.qkv.weight)
        mha.in_proj_bias.copy_(block.qkv.bias)
        mha.out_proj.weight.copy_(block.proj.weight)
        mha.out_proj.bias.copy_(block.proj.bias)
    x = torch.randn(3, 7, 32)
    present = torch.ones(3, 7, dtype=torch.bool)
    present[0, :3] = False
    present[2, 5:] = False
    y = x + mha(block.norm1(x), block.norm1(x), block.norm1(x), key_padding_mask=~present, need_weights=False)[0]
    expected = y + block.mlp(block.norm2(y))
    torch.testing.assert_close(block(x, present), expected, atol=1e-5, rtol=1e-5)


def test_the_transformer_plan_encoder_ignores_empty_slots_and_reads_order() -> None:
    """Empty slots are masked: changing what their slot embedding would add leaves the output as it is; and
    swapping two present nodes changes it (the slot embedding tells the order)."""
    from tridentnet.models.config import GraphEncoderConfig
    from tridentnet.models.encoders import GraphTransformerEncoder

    torch.manual_seed(0)
    encoder = GraphTransformerEncoder(GraphEncoderConfig(encoder="transformer", width=32, heads=4)).eval()
    plan = torch.cat([torch.randn(1, 40, 2) * 20, torch.randint(0, 3, (1, 40, 1)).float()], -1)
    plan[0, :10] = 0.0  # ten empty traversed slots
    base = encoder(plan)
    poked = plan.clone()
    with torch.no_grad():
        encoder.slot.weight[:10] += 5.0  # what an empty slot would add, were it read
    torch.testing.assert_close(encoder(poked), base, atol=1e-5, rtol=1e-5)
    swapped = plan.clone()
    swapped[0, [20, 30]] = plan[0, [30, 20]]
    assert (encoder(swapped) - base).abs().max() > 1e-3


def test_the_transformer_variant_is_an_addition_beside_the_papers() -> None:
    """graph.encoder transformer: its own name and parameter count; the paper's variants unchanged (above)."""
    import dataclasses

    from tridentnet.models.config import GraphEncoderConfig

    config = dataclasses.replace(ModelConfig(), graph=GraphEncoderConfig(encoder="transformer"))
    model = build_model(config)
    assert config.name == "TridentNetV2-STPF-T"
    assert count_parameters(model.plan_encoder) == 534_400 and count_parameters(model) == 9_267_533
    gen = model.eval().generate(make_batch(2))
    assert gen.means.shape == (2, 12, 10, 2) and torch.isfinite(gen.means).all()


def test_fusion_norm_puts_both_embeddings_at_one_scale() -> None:
    """cvae.fusion_norm: the context does not change when either embedding is scaled (by 100 here, as a map
    encoder's output grows), and equals the fusion of each embedding standardised by hand, feature by feature of
    each sample ((x - mean) / sqrt(var + 1e-5), the biased variance); no parameters are added."""
    from tridentnet.models.cvae import TrajectoryCVAE

    torch.manual_seed(0)
    cvae = TrajectoryCVAE(CVAEConfig(fusion_norm=True), 64, 32).eval()
    plain = TrajectoryCVAE(CVAEConfig(), 64, 32)
    assert count_parameters(cvae) == count_parameters(plain)
    h_plan, h_sem = torch.randn(4, 64) * 3 + 1, torch.randn(4, 32) * 0.5
    context = cvae.context(h_plan, h_sem)
    torch.testing.assert_close(cvae.context(h_plan, 100 * h_sem), context, atol=1e-4, rtol=1e-4)

    def standard(x: torch.Tensor) -> torch.Tensor:
        mean = x.mean(-1, keepdim=True)
        return (x - mean) / ((x - mean).pow(2).mean(-1, keepdim=True) + 1e-5).sqrt()

    by_hand = cvae.fusion(torch.cat([standard(h_plan), standard(h_sem)], -1))
    torch.testing.assert_close(context, by_hand, atol=1e-5, rtol=1e-5)


def test_model_config_is_the_reference_recipes_model_and_recipes_are_files() -> None:
    """One source of truth: the recipes are the YAML files in the package, and ModelConfig() is the reference
    recipe's model, not a mix of the two recipes."""
    import dataclasses
    from importlib.resources import files

    import yaml

    from tridentnet.models.recipes import RECIPES, recipe_model

    assert dataclasses.replace(ModelConfig(), recipe="reference") == recipe_model("reference")
    assert recipe_model("default") != recipe_model("reference")
    for name in ("reference", "default"):
        text = files("tridentnet.models.recipes").joinpath(f"{name}.yaml").read_text(encoding="utf-8")
        assert yaml.safe_load(text) == RECIPES[name]
    assert recipe_model("default").graph.position_scale == 10.0 and ModelConfig().graph.position_scale == 1.0
