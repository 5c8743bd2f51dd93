"""The authors' reference model: how their parameter names map onto ours (the weights are the same tensors),
and the import of their published ``state_dict`` into a model that takes our inputs and gives our outputs."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import torch

from tridentnet.errors import TridentError
from tridentnet.models.config import ModelConfig
from tridentnet.models.io import load_tensors_file, refuse_non_finite
from tridentnet.models.networks import TrajectoryGenerator, build_model
from tridentnet.models.recipes import recipe_model

# their prefix -> ours; tensors keep their suffix (weight, bias, weight_ih_l0, ...)
_PREFIXES = (
    ("map_encoder.semantic_encoder.semantic_conv.", "semantic_encoder.encoder.convs."),
    ("map_encoder.semantic_encoder.semantic_fc.0.", "semantic_encoder.encoder.fc."),
    ("map_encoder.osm_att.q_proj.", "plan_encoder.q."),
    ("map_encoder.osm_att.k_proj.", "plan_encoder.k."),
    ("map_encoder.osm_att.v_proj.", "plan_encoder.v."),
    ("map_encoder.osm_encoder.reduce_fc1.", "plan_encoder.mlp.0."),
    ("map_encoder.osm_encoder.reduce_fc2.", "plan_encoder.mlp.2."),
    ("map_encoder.fc_merged1.", "cvae.fusion.0."),
    ("map_encoder.fc_merged2.", "cvae.fusion.2."),
    ("future_traj_encoder.traj_encoder.", "cvae.recognition."),
    ("prob_dist.z_my.", "cvae.posterior."),
    ("prob_dist.z_m.", "cvae.prior."),
    ("traj_decoder.h_init.", "cvae.decoder_init."),
    ("traj_decoder.gru.", "cvae.decoder."),
    ("traj_decoder.p_y_mz_mu_t.", "cvae.mean_head."),
    ("traj_decoder.p_y_mz_cov_t.", "cvae.cov_head."),
)
UNUSED = ("future_traj_encoder.h.", "future_traj_encoder.c.")  # two Linear(2, 32) their forward never calls


def our_name(name: str) -> str | None:
    """Our parameter name for one of theirs; None for their unused layers; a clear error for anything else."""
    if name.startswith(UNUSED):
        return None
    for theirs, ours in _PREFIXES:
        if name.startswith(theirs):
            return ours + name[len(theirs):]
    raise TridentError(f"unknown reference parameter {name!r}")


def from_reference(state_dict: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """Their TridentNetV2 state_dict renamed to ours (unused layers dropped)."""
    renamed = {}
    for name, tensor in state_dict.items():
        ours = our_name(name)
        if ours is not None:
            renamed[ours] = tensor
    return renamed


def authors_config() -> ModelConfig:
    """The config their published TridentNetV2-STPF weights run under: the ``reference`` recipe's math, plan
    positions in metres, PIL's bilinear resize of the crop, and their frame (ours with both axes negated)
    inside the network. Inputs and outputs stay in our ego frame."""
    base = recipe_model("reference")
    return dataclasses.replace(base, frame="authors",
                               semantic=dataclasses.replace(base.semantic, resize="pil_bilinear"))


def read_state_dict(path: str | Path) -> dict[str, torch.Tensor]:
    """The tensors of a PyTorch ``state_dict`` file (.pth / .pt), read with ``weights_only=True`` (a file that
    holds anything but tensors and plain containers is refused, never run). Accepts the bare dict or one
    nested under ``state_dict`` / ``model``; a DDP ``module.`` prefix is dropped."""
    path = Path(path)
    raw = load_tensors_file(path, "PyTorch weights file")
    for key in ("state_dict", "model"):
        if isinstance(raw, dict) and isinstance(raw.get(key), dict):
            raw = raw[key]
    if not isinstance(raw, dict) or not raw or not all(isinstance(v, torch.Tensor) for v in raw.values()):
        raise TridentError(f"{path}: not a state_dict (expected a mapping of parameter names to tensors)")
    if not all(isinstance(k, str) for k in raw):
        raise TridentError(f"{path}: not a state_dict (a parameter name that is not a string)")
    return {k.removeprefix("module."): v for k, v in raw.items()}


def import_reference(path: str | Path) -> TrajectoryGenerator:
    """Their TridentNetV2-STPF ``state_dict`` as our model (``authors_config``), every name and shape checked."""
    theirs = read_state_dict(path)
    try:
        renamed = from_reference(theirs)
    except TridentError as err:
        raise TridentError(f"{path}: not the authors' TridentNetV2 weights: {err}") from err
    model = build_model(authors_config())
    ours = model.state_dict()
    missing = sorted(set(ours) - set(renamed))
    if missing:
        raise TridentError(f"{path}: {len(missing)} parameter(s) missing, e.g. {missing[0]!r}")
    for name, tensor in renamed.items():
        if tuple(tensor.shape) != tuple(ours[name].shape):
            raise TridentError(f"{path}: {name} has shape {tuple(tensor.shape)}, the model needs "
                               f"{tuple(ours[name].shape)} (another variant or size of the model?)")
    weights = {k: v.float() for k, v in renamed.items()}
    refuse_non_finite(weights, Path(path))
    model.load_state_dict(weights)
    return model.eval()
