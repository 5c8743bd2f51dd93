"""Weights with their config in one safetensors file: for export, the runtime and sharing."""

from __future__ import annotations

import json
from pathlib import Path

from safetensors import SafetensorError, safe_open
from safetensors.torch import load_file, save_file

from tridentnet import TridentError
from tridentnet.models.config import ModelConfig
from tridentnet.models.networks import TrajectoryGenerator, build_model


def load_tensors_file(path: str | Path, what: str) -> object:
    """``torch.load`` of a .ckpt / .pth with ``weights_only=True``: torch's restricted unpickler builds tensors,
    containers and plain values only, so a crafted pickle is refused instead of executed. ``what`` names the
    kind of file in the errors."""
    import pickle
    import warnings

    import torch

    path = Path(path)
    if not path.is_file():
        raise TridentError(f"{path}: no such {what}")
    try:
        with warnings.catch_warnings():  # torch warns of pickle protocols it did not write: noise beside our line
            warnings.filterwarnings("ignore", message="Detected pickle protocol", category=UserWarning)
            return torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as err:
        raise TridentError(f"{path}: refused: the file holds objects other than weights (not loaded)") from err
    except Exception as err:  # noqa: BLE001 - any unreadable file is the user's to fix
        raise TridentError(f"{path}: not a readable {what} ({type(err).__name__})") from err


def save_model(model: TrajectoryGenerator, path: str | Path, loader: dict | None = None) -> None:
    """Weights, their config, the package version and (when given) the loader config that built the
    training targets, in one safetensors file (written beside, then renamed)."""
    from tridentnet import __version__

    path = Path(path)
    tmp = path.with_suffix(path.suffix + ".tmp")
    tensors = {k: v.detach().cpu().contiguous() for k, v in model.state_dict().items()}
    metadata = {"tridentnet_config": json.dumps(model.config.to_dict()), "tridentnet_version": __version__}
    if loader:
        metadata["tridentnet_loader"] = json.dumps(loader)
    save_file(tensors, str(tmp), metadata=metadata)
    tmp.replace(path)


def read_loader_config(path: str | Path) -> dict | None:
    """The loader config saved with a model file, if any."""
    with safe_open(str(path), framework="pt") as f:
        meta = f.metadata() or {}
    return json.loads(meta["tridentnet_loader"]) if "tridentnet_loader" in meta else None


def load_model(path: str | Path) -> TrajectoryGenerator:
    path = Path(path)
    try:

        with safe_open(str(path), framework="pt") as f:
            meta = f.metadata() or {}
        tensors = load_file(str(path))
    except (OSError, SafetensorError) as err:
        raise TridentError(f"{path}: not a readable safetensors file ({err})") from err
    if "tridentnet_config" not in meta:
        raise TridentError(f"{path}: no tridentnet config in its metadata")
    try:
        model = build_model(ModelConfig.from_dict(json.loads(meta["tridentnet_config"])))
    except (json.JSONDecodeError, TypeError) as err:
        raise TridentError(f"{path}: its tridentnet config is not readable ({err})") from err
    try:
        model.load_state_dict(tensors)
    except RuntimeError as err:  # missing, unexpected or wrongly shaped tensors
        first = str(err).splitlines()[1].strip() if len(str(err).splitlines()) > 1 else str(err)
        raise TridentError(f"{path}: its weights do not match the model its config describes ({first})") from err
    return model.eval()
