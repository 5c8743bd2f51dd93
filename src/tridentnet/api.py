"""The Python API: load a model, read a sample, predict.

    model = tridentnet.load("runs/x/model.safetensors")      # or a .ckpt, or the authors' .pth
    sample = tridentnet.read_sample("DATA/test/seg/graphs/12.json")
    pred = model.predict(sample)                             # modes, probabilities, arg-max; ego frame

A sample carries both plans: the graph (TridentNetV2) and, where its dataset has routed/ images, the rasterized
plan (the TridentNet baseline); each model reads its own.

Everything is in the ego frame (x forward, y left, metres). Inputs are checked here, with errors that say what
was expected, instead of failing deep inside a layer.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import overload

import numpy as np
import torch

from tridentnet.data.layout import GRAPHS, ROUTED, SEMANTIC, read_graph, read_routed, read_semantic
from tridentnet.data.meta import META_FILE, Conventions, DatasetMeta
from tridentnet.data.plan import (
    CROSSING,
    FEATURE_CROSSING,
    FEATURE_STOP_OR_SIGNAL,
    FEATURE_TRAVERSED,
    PRESENT,
    STOP_OR_SIGNAL,
    TRAVERSED,
    plan_features,
    plan_from_graph,
)
from tridentnet.errors import TridentError
from tridentnet.geometry import GEOMETRY
from tridentnet.models import ModelConfig, TrajectoryGenerator
from tridentnet.models.networks import Generation
from tridentnet.semantic import PALETTE


@dataclass(frozen=True)
class Sample:
    """One model input: the class-id crop, the plan graph and (for the raster baseline) the plan raster."""

    semantic: np.ndarray  # (S, S) uint8 class ids, ego at the centre, forward up
    plan_xy: np.ndarray  # (P + F, 2) float32 node positions, ego frame, metres; traversed first, then planned
    plan_flags: np.ndarray  # (P + F,) uint8 bit flags (tridentnet.data.plan): present, traversed, stop, crossing
    source: Path | None = None  # the JSON it was read from
    resolution: float | None = None  # m/px of the crop, from its dataset's conventions (None: not known)
    # (3, R, R) uint8 RGB: the route raster the baseline reads (routed/<j>.png; black none, white roads, green
    # the route), north-up turned by the IMU heading, GPS fix at the centre; None where there is none
    raster: np.ndarray | None = None


@dataclass(frozen=True)
class Prediction:
    """The model's answer for one sample."""

    modes: np.ndarray  # (K, H, 2) mean waypoints of every mode, ego frame, metres
    covariances: np.ndarray  # (K, H, 2, 2)
    probabilities: np.ndarray  # (K,) prior p(z | m), sums to 1
    trajectory: np.ndarray  # (H, 2) the chosen mode's waypoints
    best: int  # index of the chosen mode: the prior's arg-max, or the model's selection rule's pick


def _meta_for(json_path: Path) -> DatasetMeta:
    """The conventions of the dataset a sample JSON belongs to: the nearest meta.json among the folders
    above its segment (dataset root or split), else the authors' conventions."""
    segment = json_path.parent.parent
    for folder in (segment, segment.parent, segment.parent.parent):
        if (folder / META_FILE).is_file():
            return DatasetMeta.load(folder)
    return DatasetMeta()


def read_sample(path: str | Path, *, conventions: Conventions | None = None,
                traversed: int = GEOMETRY.traversed, planned: int = GEOMETRY.planned) -> Sample:
    """A sample from ``<segment>/graphs/<j>.json`` and its ``<segment>/semantic/<j>.png``, in any layout the
    loader reads (the dataset's meta.json gives the conventions, or pass ``conventions``)."""
    path = Path(path)
    if path.suffix != ".json" or path.parent.name != GRAPHS:
        raise TridentError(f"{path}: expected a sample JSON at <segment>/{GRAPHS}/<j>.json")
    if not path.is_file():
        raise TridentError(f"{path}: no such sample")
    conv = conventions or _meta_for(path).conventions
    graph = read_graph(path)
    if graph.get("is_sample", True) is False:
        raise TridentError(f"{path}: a context frame (is_sample: false; poses for the targets), not a sample")
    png = path.parent.parent / SEMANTIC / f"{path.stem}.png"
    if not png.is_file():
        raise TridentError(f"{path}: its semantic crop {png} is missing")
    xy, flags = plan_from_graph(graph, traversed, planned, conv.node_frame)
    semantic = read_semantic(png, conv.channel_order, conv.crop_size)
    routed = path.parent.parent / ROUTED / f"{path.stem}.png"
    raster = read_routed(routed, conv.channel_order, conv.raster_size) if routed.is_file() else None
    return Sample(semantic=semantic, plan_xy=xy, plan_flags=flags, source=path, resolution=conv.resolution,
                  raster=raster)


class Model:
    """A trained trajectory generator ready to predict (eval mode, no gradients)."""

    def __init__(self, net: TrajectoryGenerator, *, device: str | torch.device = "cpu", backend: str = "auto",
                 precision: str = "auto") -> None:
        self.net = net.eval().to(device)
        self.device = torch.device(device)
        self._fast = None
        self.choice = None  # tridentnet.models.auto.Choice, where auto chose the path
        from tridentnet.training.calibration import MapInputs  # the check and int8 calibration inputs: the map's

        if "auto" in (backend, precision):
            from tridentnet.models.auto import HowCalled, choose

            # each path timed as predict will call it: the checks, the batching and the arrays out included
            how = HowCalled(prepare=self._timing_sample, call=lambda fn, sample: self._predictions(fn, [sample]))
            self.choice = choose(self.net, precision, backend, inputs=MapInputs(), how=how)
            precision, backend = self.choice.precision, self.choice.backend
        self.precision, self.backend = precision, backend
        if backend != "eager" or precision != "fp32":  # tridentnet.models.fast: a faster copy for predict
            from tridentnet.models.fast import FastGenerator

            self._fast = FastGenerator(self.net, precision=precision, backend=backend, calibration=MapInputs())

    @property
    def config(self) -> ModelConfig:
        return self.net.config

    def __repr__(self) -> str:
        return f"Model({self.config.name}, recipe={self.config.recipe}, frame={self.config.frame})"

    def _check(self, sample: Sample) -> None:
        cfg = self.config
        size, nodes = cfg.crop_size, cfg.graph.nodes
        semantic = np.asarray(sample.semantic)
        if semantic.shape != (size, size):
            raise TridentError(f"semantic: expected a ({size}, {size}) class-id crop, got shape {semantic.shape}")
        if sample.resolution is not None and sample.resolution != cfg.resolution:
            raise TridentError(f"semantic: a crop at {sample.resolution} m/px ({sample.source or 'the sample'}); "
                               f"{cfg.name} was trained at {cfg.resolution} m/px")
        if semantic.dtype.kind not in "ui":
            raise TridentError(f"semantic: expected integer class ids, got dtype {semantic.dtype}")
        if semantic.size and (semantic.min() < 0 or semantic.max() >= len(PALETTE)):
            raise TridentError(f"semantic: class ids must lie in 0..{len(PALETTE) - 1}, found "
                             f"{int(semantic.min())}..{int(semantic.max())}")
        xy, flags = np.asarray(sample.plan_xy), np.asarray(sample.plan_flags)
        if xy.shape != (nodes, 2) or flags.shape != (nodes,):
            raise TridentError(f"plan: expected plan_xy ({nodes}, 2) and plan_flags ({nodes},), got {xy.shape} and "
                             f"{flags.shape}")
        if not np.isfinite(xy).all():
            raise TridentError("plan_xy: every node position must be finite")
        if not (flags & PRESENT).any():
            raise TridentError("plan_flags: no node is present; the model needs a plan")
        if self.net.plan_key == "raster":
            shape = (3, cfg.raster_size, cfg.raster_size)
            if sample.raster is None:
                raise TridentError(f"{cfg.name} reads the rasterized plan: the sample has none (its dataset has no "
                                   "routed/ images; OnlineGenerator draws it from the route)")
            raster = np.asarray(sample.raster)
            if raster.shape != shape or raster.dtype != np.uint8:
                raise TridentError(f"raster: expected a {shape} uint8 RGB image, got {raster.shape} {raster.dtype}")

    def _batch(self, samples: Sequence[Sample]) -> dict[str, torch.Tensor]:
        for sample in samples:
            self._check(sample)
        semantic = torch.from_numpy(np.stack([np.asarray(s.semantic, np.uint8) for s in samples]))
        xy = torch.from_numpy(np.stack([np.asarray(s.plan_xy, np.float32) for s in samples]))
        flags = torch.from_numpy(np.stack([np.asarray(s.plan_flags, np.uint8) for s in samples]))
        if self.net.plan_key == "raster":
            rasters = np.stack([np.asarray(s.raster) for s in samples])  # (B, 3, R, R) uint8
            batch = {"semantic": semantic, "raster": torch.from_numpy(rasters)}
        else:
            batch = {"semantic": semantic, "plan": plan_features(xy, flags, self.config.variant)}
        return {k: v.to(self.device) for k, v in batch.items()}

    @overload
    def predict(self, sample: Sample) -> Prediction: ...

    @overload
    def predict(self, sample: Sequence[Sample]) -> list[Prediction]: ...

    def predict(self, sample: Sample | Sequence[Sample]) -> Prediction | list[Prediction]:
        """The modes, their probabilities and the arg-max trajectory of one sample (or of a list of them)."""
        single = isinstance(sample, Sample)
        samples: list[Sample] = [sample] if isinstance(sample, Sample) else list(sample)
        if not samples or not all(isinstance(s, Sample) for s in samples):
            raise TridentError("predict: expected a Sample or a non-empty list of Samples (tridentnet.read_sample)")
        out = self._predictions(self._fast or self._eager, samples)
        return out[0] if single else out

    def _eager(self, semantic: torch.Tensor, plan: torch.Tensor) -> Generation:
        return self.net.generate({"semantic": semantic, self.net.plan_key: plan})

    def _predictions(self, fn: Callable[[torch.Tensor, torch.Tensor], Generation],
                     samples: Sequence[Sample]) -> list[Prediction]:
        """``samples`` checked, batched and run through path ``fn``, the modes as arrays."""
        batch = self._batch(samples)
        with torch.inference_mode():
            gen = fn(batch["semantic"], batch[self.net.plan_key])
        return [Prediction(modes=gen.means[i].cpu().numpy(), covariances=gen.covariances[i].cpu().numpy(),
                           probabilities=gen.probabilities[i].cpu().numpy(),
                           trajectory=gen.trajectory[i].cpu().numpy(), best=int(gen.chosen[i]))
                for i in range(len(samples))]

    def _timing_sample(self, semantic: torch.Tensor, plan: torch.Tensor) -> Sample:
        """A Sample of the shapes ``predict`` reads, from a batch-1 model input (semantic (1, S, S) uint8; plan
        (1, P + F, 3) graph features or (1, 3, R, R) raster), for timing the paths as ``predict`` runs them."""
        crop = semantic[0].cpu().numpy()
        if self.net.plan_key == "raster":
            xy, flags = np.zeros((self.config.graph.nodes, 2), np.float32), np.full(self.config.graph.nodes, PRESENT,
                                                                                    np.uint8)
            return Sample(crop, xy, flags, raster=plan[0].cpu().numpy())
        features = plan[0].cpu().numpy()  # (N, 3): x, y, code; an empty slot all 0
        code = np.rint(features[:, 2]).astype(np.int64)
        flags = np.where(np.abs(features).sum(1) > 0, PRESENT, 0) | np.select(
            [code == FEATURE_TRAVERSED, code == FEATURE_STOP_OR_SIGNAL, code == FEATURE_CROSSING],
            [TRAVERSED, STOP_OR_SIGNAL, CROSSING], 0)  # the flags plan_features makes these codes of again
        flags[0] |= PRESENT  # a plan with no node is refused (an empty slot stays all 0 either way)
        return Sample(crop, features[:, :2].astype(np.float32), flags.astype(np.uint8))


def load(path: str | Path, *, device: str | torch.device = "cpu", backend: str = "auto",
         precision: str = "auto") -> Model:
    """A model from our ``model.safetensors`` or Lightning ``.ckpt``, or from the authors' published
    ``state_dict`` (``.pth`` / ``.pt``, converted on the fly; ``tridentnet import-weights`` saves it).
    ``backend`` ("auto", "eager", "jit", "compile", "autotune", "onnx") and ``precision`` ("auto", "fp32",
    "bf16", "int8") choose how ``predict`` runs (``tridentnet.models.fast``; results/speed/README.md has their speed and
    accuracy). ``auto`` (the default) is the fastest path that passes the accuracy check on this CPU, measured
    once and cached (``tridentnet.models.auto``); ``backend="eager", precision="fp32"`` is the model as trained."""
    path = Path(path)
    if not path.is_file():
        raise TridentError(f"{path}: no such model file")
    if path.suffix in (".pth", ".pt"):
        from tridentnet.models.reference import import_reference

        return Model(import_reference(path), device=device, backend=backend, precision=precision)
    if path.suffix == ".safetensors":  # our model file: no Lightning, the network built once
        from tridentnet.models.io import load_model

        return Model(load_model(path), device=device, backend=backend, precision=precision)
    from tridentnet.training.module import load_checkpoint

    return Model(load_checkpoint(path).net, device=device, backend=backend, precision=precision)
