"""The authors' reference model: how their parameter names map onto ours (the weights are the same tensors)."""

from __future__ import annotations

import torch

from tridentnet import TridentError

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
