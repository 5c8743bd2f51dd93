"""Weights with their config in one safetensors file: for export, the runtime and sharing."""

from __future__ import annotations

import json
import math
from pathlib import Path

import torch
from safetensors import SafetensorError, safe_open
from safetensors.torch import load_file, save

from tridentnet.config import from_dict
from tridentnet.errors import Option, TridentError
from tridentnet.files import loads_json, regular_file, shown, write_atomic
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
    except Exception as err:
        raise TridentError(f"{path}: not a readable {what} ({type(err).__name__})") from err


def save_model(model: TrajectoryGenerator, path: str | Path, loader: dict | None = None, force: bool = False) -> None:
    """Weights, their config, the package version and (when given) the loader config that built the
    training targets, in one safetensors file (tridentnet.files.write_atomic). The metadata's JSON has sorted
    keys, so the same weights and config always give the same bytes."""
    from tridentnet.version import __version__

    tensors = {k: v.detach().cpu().contiguous() for k, v in model.state_dict().items()}
    refuse_non_finite(tensors, Path(path))
    metadata = {"tridentnet_config": json.dumps(model.config.to_dict(), sort_keys=True),
                "tridentnet_version": __version__}
    if loader:
        metadata["tridentnet_loader"] = json.dumps(loader, sort_keys=True)
    write_atomic(path, lambda tmp: tmp.write_bytes(canonical_safetensors(save(tensors, metadata=metadata))),
                 force=force, what=Option("out"))


def canonical_safetensors(blob: bytes) -> bytes:
    """The same file with its JSON header's keys sorted: safetensors writes them in hash-map order, which varies
    from run to run, so identical weights would hash differently. Offsets count from the data's start, so a
    header of another length changes nothing else; it stays padded with spaces to 8 bytes, as safetensors does."""
    import struct

    (length,) = struct.unpack("<Q", blob[:8])
    header = json.loads(blob[8 : 8 + length])
    text = json.dumps(header, sort_keys=True, separators=(",", ":")).encode()
    text += b" " * (-len(text) % 8)
    return struct.pack("<Q", len(text)) + text + blob[8 + length :]


def refuse_non_finite(tensors: dict[str, torch.Tensor], path: Path) -> None:
    """One line naming the first parameter that holds a NaN or an infinity: such weights predict nothing."""
    for name, tensor in tensors.items():
        if tensor.is_floating_point() and not bool(torch.isfinite(tensor).all()):
            raise TridentError(f"{shown(path)}: parameter {name} holds NaN or infinite values; refused")


def check_shapes(config: ModelConfig, shapes: dict[str, tuple[int, ...]], path: Path) -> None:
    """The tensors a config implies (built on the meta device: no memory) against those in a file, before the
    model is allocated: a config that asks for a billion weights the file does not hold is refused here."""
    with torch.device("meta"):
        wanted = {k: tuple(v.shape) for k, v in build_model(config).state_dict().items()}
    missing = [k for k in wanted if k not in shapes]
    extra = [k for k in shapes if k not in wanted]
    wrong = [k for k in wanted if k in shapes and tuple(shapes[k]) != wanted[k]]
    if missing or extra or wrong:
        first = (f"{len(missing)} missing, e.g. {missing[0]}" if missing
                 else f"{len(extra)} unexpected, e.g. {extra[0]}" if extra
                 else f"{wrong[0]}: {tuple(shapes[wrong[0]])} in the file, {wanted[wrong[0]]} in the config")
        n_file = sum(math.prod(s) for s in shapes.values())
        n_config = sum(math.prod(s) for s in wanted.values())
        raise TridentError(f"{shown(path)}: its weights do not match the model its config describes ({first}; "
                           f"{n_file:,} parameters in the file, {n_config:,} implied by the config)")


def _metadata_json(meta: dict[str, str], key: str, path: Path) -> object:
    return loads_json(meta[key], key)


def read_loader_config(path: str | Path) -> dict | None:
    """The loader config saved with a model file, if any (checked: LoaderConfig's types and ranges)."""
    from tridentnet.config import to_dict
    from tridentnet.data.config import LoaderConfig

    path = Path(path)
    with safe_open(str(path), framework="pt") as f:
        meta = f.metadata() or {}
    if "tridentnet_loader" not in meta:
        return None
    try:
        return to_dict(from_dict(LoaderConfig, _metadata_json(meta, "tridentnet_loader", path), "loader"))  # type: ignore[arg-type]
    except TridentError as err:
        raise TridentError(f"{shown(path)}: its loader config is not valid ({err})") from err


def read_model_config(path: Path, meta: dict[str, str]) -> ModelConfig:
    """The model config in a model file's metadata, parsed into the frozen dataclasses with types and ranges
    checked; one line naming the field on failure."""
    if "tridentnet_config" not in meta:
        raise TridentError(f"{shown(path)}: no tridentnet config in its metadata")
    try:
        return ModelConfig.from_dict(_metadata_json(meta, "tridentnet_config", path))  # type: ignore[arg-type]
    except TridentError as err:
        raise TridentError(f"{shown(path)}: its tridentnet config is not valid ({err})") from err


def read_weights(path: str | Path) -> tuple[ModelConfig, dict[str, torch.Tensor]]:
    """A model file's config and tensors: the config checked, the tensor shapes checked against it before anything
    is allocated, the weights checked finite. Builds no network."""
    path = Path(path)
    regular_file(path, "model file")
    try:
        with safe_open(str(path), framework="pt") as f:
            meta = f.metadata() or {}
            shapes = {key: tuple(f.get_slice(key).get_shape()) for key in f.keys()}  # noqa: SIM118 - the header only (safe_open is not iterable)
        config = read_model_config(path, meta)
        check_shapes(config, shapes, path)
        tensors = load_file(str(path))
    except (OSError, SafetensorError) as err:
        raise TridentError(f"{shown(path)}: not a readable safetensors file ({err})") from err
    refuse_non_finite(tensors, path)
    return config, tensors


def load_model(path: str | Path) -> TrajectoryGenerator:
    """A model file's network (``read_weights``), built once, in eval mode."""
    config, tensors = read_weights(path)
    model = build_model(config)
    model.load_state_dict(tensors)
    return model.eval()
