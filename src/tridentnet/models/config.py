"""Frozen hyperparameter configs of the models; the defaults are the authors' reference (docs/design.md §2)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal, get_args

from tridentnet.config import bounded, check_ranges, from_dict, to_dict
from tridentnet.errors import TridentError
from tridentnet.geometry import GEOMETRY, Geometry

ModelName = Literal["tridentnet_v2", "tridentnet"]
Variant = Literal["pf", "stpf", "stcpf"]
Selection = Literal["prior", "drivable"]  # ModelConfig.selection (tridentnet.models.selection)
Inputs = Literal["both", "plan", "map"]  # what the network reads (ModelConfig.inputs)
# the inference paths of tridentnet.models.fast: arithmetic and backend (training's precision: training.config)
Precision = Literal["fp32", "bf16", "int8"]
Backend = Literal["eager", "jit", "compile", "autotune", "onnx"]
# what a user asks for: a path, or "auto" (tridentnet.models.auto: the fastest path that passes on this CPU)
PrecisionChoice = Literal["auto", "fp32", "bf16", "int8"]
BackendChoice = Literal["auto", "eager", "jit", "compile", "autotune", "onnx"]
MODEL_NAMES: tuple[str, ...] = get_args(ModelName)
VARIANTS: tuple[str, ...] = get_args(Variant)
SELECTIONS: tuple[str, ...] = get_args(Selection)

IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)


@dataclass(frozen=True)
class ConvEncoderConfig:
    """Conv stack (no padding, LeakyReLU between convs) + flatten + Linear; used for the semantic crop and
    for the baseline's rasterized plan."""

    in_channels: int = bounded(3, 1, 16)  # image channels (RGB)
    input_size: int = bounded(200, 8, 1024)  # the image is resized to input_size x input_size first
    channels: tuple[int, ...] = bounded((32, 48, 64, 64), 1, 1024)  # output channels of each conv
    kernels: tuple[int, ...] = bounded((7, 5, 3, 3), 1, 31)  # kernel size of each conv
    strides: tuple[int, ...] = bounded((2, 2, 2, 2), 1, 8)  # stride of each conv
    out_dim: int = bounded(1024, 1, 8192)  # the embedding's size
    shift: float = bounded(0.5, -10, 10)  # pixels scaled to [0, 1], minus shift, then normalised
    mean: tuple[float, ...] = bounded(IMAGENET_MEAN, -10, 10)  # per-channel normalisation (ImageNet's)
    std: tuple[float, ...] = bounded(IMAGENET_STD, 0, 100, lo_open=True)  # per-channel normalisation
    # how the image is brought to input_size: "area" (box average; ours) or "pil_bilinear" (PIL's BILINEAR
    # resize of 8-bit RGB, rounded after each axis as PIL does: the authors' preprocessing, for their weights)
    resize: Literal["area", "pil_bilinear"] = "area"
    # dropout on the flattened conv features before the Linear, while training (0: off, the reference); the
    # Linear over 64 x 11 x 11 features holds most of the encoder's weights and is where it memorises roads
    dropout: float = bounded(0.0, 0, 1)

    def feature_size(self) -> int:
        size = self.input_size
        for k, s in zip(self.kernels, self.strides, strict=True):
            size = (size - k) // s + 1
        if size <= 0:
            raise TridentError(f"conv stack reduces a {self.input_size}px input to nothing")
        return size


@dataclass(frozen=True)
class GraphEncoderConfig:
    """Self-attention over the (P + F) x 3 plan graph, then an MLP (paper Eq. 2)."""

    traversed: int = bounded(GEOMETRY.traversed, 1, 256)  # P
    planned: int = bounded(GEOMETRY.planned, 1, 256)  # F
    node_dim: int = bounded(3, 3, 3)  # (px, py, feature code)
    # Node positions are divided by this many metres before the encoder. The reference feeds raw metres
    # (position_scale=1, the default: ModelConfig() is the reference recipe's model); at 10 (the default
    # recipe) the attention and the MLP start unsaturated and training converges far faster
    # (docs/decisions.md). Same parameters either way.
    position_scale: float = bounded(1.0, 0, 1e4, lo_open=True)
    hidden: int = bounded(2400, 1, 16384)  # the plan MLP's hidden width (paper encoder)
    out_dim: int = bounded(1024, 1, 8192)  # the plan embedding's size
    # "paper": Eq. 2, one attention over the raw 3-number nodes and a flat MLP (PF, STPF, STCPF exactly).
    # "transformer": each node embedded to ``width`` (its position, its code, its slot: order and part), ``layers``
    # pre-norm self-attention blocks of ``heads`` heads over the nodes present, masked mean and max pooling, a
    # Linear to out_dim (models.encoders.GraphTransformerEncoder); the same inputs, the same CVAE
    encoder: Literal["paper", "transformer"] = "paper"
    width: int = bounded(128, 8, 4096)  # node embedding width (transformer encoder)
    heads: int = bounded(4, 1, 64)  # attention heads (transformer encoder)
    layers: int = bounded(2, 1, 24)  # attention blocks (transformer encoder)

    @property
    def nodes(self) -> int:
        return self.traversed + self.planned


@dataclass(frozen=True)
class CVAEConfig:
    """Fusion, 12-mode categorical latent, Bi-LSTM recognition branch and GRU decoder."""

    modes: int = bounded(12, 1, 64)  # K, the latent's discrete modes
    horizon: int = bounded(GEOMETRY.horizon, 1, 100)  # H, waypoints a mode
    fusion_hidden: int = bounded(256, 1, 8192)  # the fusion MLP's hidden width
    context_dim: int = bounded(128, 1, 8192)  # h_m
    lstm_hidden: int = bounded(32, 1, 4096)  # the posterior's Bi-LSTM width
    decoder_hidden: int = bounded(128, 1, 4096)  # the GRU decoder's width
    logit_clamp: float = bounded(2.5, 0, 100, lo_open=True)  # prior and posterior logits bounded to +-this
    var_min: float = bounded(0.2, 0, 100, lo_open=True)  # the waypoint variances' lower bound, m^2
    var_max: float = bounded(1.0, 0, 100, lo_open=True)  # the waypoint variances' upper bound, m^2
    cov_abs_max: float = bounded(0.1, 0, 100)  # the covariances' bound, m^2
    # "hard": the reference's clamps (zero gradient outside the bounds). "soft": the same ranges reached
    # smoothly, so a gradient always flows: logits = limit * tanh(centred / limit), each variance
    # var_min + (var_max - var_min) * sigmoid(raw), the covariance cov_abs_max * tanh(raw).
    bounds: Literal["hard", "soft"] = "hard"
    # each waypoint's mean as the last one's plus Linear(h_t), which needs weights 10x smaller for a 30 m horizon
    # and trains much faster (false: each step's mean is Linear(h_t), the reference; same parameter count)
    increments: bool = False
    # dropout on the fusion input [h_plan, h_sem] while training (0: off, the reference)
    dropout: float = bounded(0.0, 0, 1)
    # each embedding normalised to zero mean and unit variance over its features (a LayerNorm without weights: no
    # parameters) before the fusion reads them: the plan's and the map's embeddings enter at one scale, however far
    # apart their encoders start or drift (False: the reference; docs/decisions.md, "Why the graph models spiked")
    fusion_norm: bool = False


@dataclass(frozen=True)
class LossConfig:
    """Paper Eq. 1: -ELBO + MSE, with switches for ablations."""

    # per-waypoint log-likelihood clamped at this maximum; None = no clamp
    ll_clamp: float | None = bounded(6.0, -1e6, 1e6)
    mse: bool = True  # add the MSE of the most likely posterior mode
    # "mean": the mean of the squared error over all H x 2 coordinates (the reference);
    # "sum_xy": squared distance summed over x and y, mean over waypoints (2x "mean")
    mse_reduction: Literal["mean", "sum_xy"] = "mean"
    kl_weight: float = bounded(1.0, 0, 1e6)  # weight of KL(q || p) in -ELBO (1: the paper's Eq. 1)
    # which mode the MSE term trains: "posterior" (q's arg-max, the paper), "closest" (the mode nearest the
    # truth, winner-takes-all: each mode specialises, the modes cannot collapse into one) or "both" (the sum of
    # the two terms: q's arg-max still learns every sample, and the nearest mode is pulled further towards it)
    mse_mode: Literal["posterior", "closest", "both"] = "posterior"
    # with mse_mode "closest": the MSE trains the wta_top_k_start nearest modes at the start of training, and
    # that number falls geometrically to 1 over the first wta_anneal fraction of the epochs (evolving
    # winner-takes-all: every mode is pulled into the data before the modes specialise, so fewer stay unused)
    # (1: plain winner-takes-all from the first step)
    wta_top_k_start: int = bounded(1, 1, 64)
    wta_anneal: float = bounded(0.5, 0, 1)  # the share of training over which the top-k falls to 1
    # weight of the off-road term: the mean depth (metres) of all modes' waypoints inside sidewalk or
    # vegetation cells of the sample's crop (0: off, the paper)
    offroad_weight: float = bounded(0.0, 0, 1e6)
    # metres of road beside sidewalk or vegetation that the off-road term already charges for (models.offroad):
    # its gradient then moves waypoints off the kerb before they cross it (0: depth inside the violation only)
    offroad_margin: float = bounded(0.0, 0, 100)
    # weight of a cross-entropy that teaches the posterior q(z|m,y) which mode lies closest to the truth (the
    # mixture's own answer to "which mode explains y"); breaks the symmetry that lets q collapse onto the prior
    # (0: off, the paper)
    posterior_ce_weight: float = bounded(0.0, 0, 1e6)
    # weight of a cross-entropy that teaches the prior p(z|m) directly which mode lies closest to the truth (with
    # mse_mode "closest": the winner-takes-all regression and mode classifier of MultiPath-style planners; the
    # arg-max is then the prior's guess of the best mode) (0: off, the paper)
    prior_ce_weight: float = bounded(0.0, 0, 1e6)
    # which modes the mixture log-likelihood trains: "all" (the paper: every mode, weighted per waypoint by
    # its responsibility) or "closest" (the same value, but its gradient reaches only the Gaussians of the mode
    # nearest the truth; the weights q still learn from all of them): losing modes are no longer pulled in, which
    # keeps the modes apart under long training (the recipe notebook, "What closes the modes")
    ll_modes: Literal["all", "closest"] = "all"
    # with ll_modes "closest": the fraction of the run's epochs that still train every mode ("all"), before the
    # cut or the fade (the pull fits the modes to the data fast early on, and closes them only later) (0: from the
    # start)
    ll_closest_from: float = bounded(0.0, 0, 1)
    # with ll_modes "closest": the fraction of the run over which the losing modes' share of the likelihood's
    # gradient fades linearly from 1 (at ll_closest_from) to ll_pull_floor, instead of the cut in one step (0: the
    # step)
    ll_closest_ramp: float = bounded(0.0, 0, 1)
    # with ll_modes "closest": the share of the likelihood's gradient the losing modes keep after the cut or the
    # fade, to the end of the run (0: none; with ll_closest_from 0, a weaker pull all along)
    ll_pull_floor: float = bounded(0.0, 0, 1)
    # each waypoint's error passes at most this many metres' worth of gradient to the likelihood and the MSE (their
    # values unchanged): one far-off sample can then not set a batch's direction (docs/decisions.md, "Why the
    # graph models spiked") (0: off, the paper)
    residual_clip: float = bounded(0.0, 0, 1e4)


@dataclass(frozen=True)
class ModelConfig:
    """Everything that defines a model; saved with its weights."""

    model: ModelName = "tridentnet_v2"
    variant: Variant = "stpf"  # node features of the plan graph (TridentNetV2 only)
    crop_size: int = bounded(GEOMETRY.crop_size, 8, 4096)  # semantic crop, pixels
    resolution: float = bounded(GEOMETRY.resolution, 0, 100, lo_open=True)  # semantic crop, m/px
    semantic: ConvEncoderConfig = field(default_factory=ConvEncoderConfig)
    graph: GraphEncoderConfig = field(default_factory=GraphEncoderConfig)
    raster: ConvEncoderConfig = field(default_factory=ConvEncoderConfig)  # TridentNet baseline only
    raster_size: int = bounded(GEOMETRY.raster_size, 8, 4096)  # rasterized plan, pixels
    raster_resolution: float = bounded(GEOMETRY.raster_resolution, 0, 100, lo_open=True)  # rasterized plan, m/px
    cvae: CVAEConfig = field(default_factory=CVAEConfig)
    loss: LossConfig = field(default_factory=LossConfig)
    recipe: str = "custom"  # the named recipe this config was made from (tridentnet.models.recipes), if any
    # the frame the network computes in: "ego" (ours, x forward, y left) or "authors" (both axes negated: the
    # frame of the authors' published weights). Inputs and outputs are always in the ego frame; "authors"
    # negates plan positions on the way in and trajectories on the way out (covariances are unchanged).
    frame: Literal["ego", "authors"] = "ego"
    # which mode is the trajectory (tridentnet.models.selection): "prior", the prior's arg-max (the paper), or
    # "drivable", the most likely mode that stays off sidewalk and vegetation in the crop (the default recipe)
    selection: Selection = "prior"
    # what the network reads (the study's ablations): "both" (the paper's), "plan" (no semantic map: its
    # embedding is zero and the encoder never runs) or "map" (no plan: the plan's embedding is zero)
    inputs: Inputs = "both"

    def __post_init__(self) -> None:
        if self.model not in MODEL_NAMES:
            raise TridentError(f"unknown model {self.model!r}; choose one of {', '.join(MODEL_NAMES)}")
        if self.variant not in VARIANTS:
            raise TridentError(f"unknown variant {self.variant!r}; choose one of {', '.join(VARIANTS)}")
        if self.frame not in ("ego", "authors"):
            raise TridentError(f"unknown model frame {self.frame!r}; choose ego or authors")
        if self.inputs not in ("both", "plan", "map"):
            raise TridentError(f"unknown inputs {self.inputs!r}; choose both, plan or map")
        if self.selection not in SELECTIONS:
            raise TridentError(f"unknown mode selection {self.selection!r}; choose one of {', '.join(SELECTIONS)}")
        check_ranges(self)
        cut = {k: getattr(self.loss, k) for k in ("ll_closest_from", "ll_closest_ramp", "ll_pull_floor")}
        if self.loss.ll_modes == "all" and any(cut.values()):
            given = ", ".join(f"loss.{k} {v}" for k, v in cut.items() if v)
            raise TridentError(f"{given}: cut the likelihood's pull on the losing modes; they need loss.ll_modes "
                               "closest, not all")
        if self.graph.encoder not in ("paper", "transformer"):
            raise TridentError(f"unknown graph.encoder {self.graph.encoder!r}; choose paper or transformer")
        if self.graph.width % self.graph.heads:
            raise TridentError(f"graph.width {self.graph.width} is not a multiple of graph.heads {self.graph.heads}")
        if self.cvae.var_min > self.cvae.var_max:
            raise TridentError(f"cvae.var_min {self.cvae.var_min} exceeds cvae.var_max {self.cvae.var_max}")
        for part in ("semantic", "raster"):
            encoder = getattr(self, part)
            if not len(encoder.channels) == len(encoder.kernels) == len(encoder.strides) >= 1:
                raise TridentError(f"{part}: channels, kernels and strides must be equally long (>= 1)")
            if len(encoder.mean) != encoder.in_channels or len(encoder.std) != encoder.in_channels:
                raise TridentError(f"{part}: mean and std need one value per input channel ({encoder.in_channels})")
            encoder.feature_size()

    def to_dict(self) -> dict:
        return to_dict(self)

    @classmethod
    def from_dict(cls, data: dict) -> ModelConfig:
        return from_dict(cls, data)

    @property
    def geometry(self) -> Geometry:
        """The sizes this model was built for (the waypoint spacing is its loader's: the default here)."""
        return Geometry(horizon=self.cvae.horizon, traversed=self.graph.traversed, planned=self.graph.planned,
                        crop_size=self.crop_size, resolution=self.resolution, raster_size=self.raster_size,
                        raster_resolution=self.raster_resolution)

    @property
    def geometry_fields(self) -> tuple[str, ...]:
        """The sizes a dataset must share with this model: the crop's, and the plan raster's for TridentNet."""
        crop = ("crop_size", "resolution")
        return (*crop, "raster_size", "raster_resolution") if self.model == "tridentnet" else crop

    @property
    def name(self) -> str:
        """Short human name: 'TridentNetV2-STPF' or 'TridentNet (raster)'."""
        name = f"TridentNetV2-{self.variant.upper()}" if self.model == "tridentnet_v2" else "TridentNet (raster)"
        if self.model == "tridentnet_v2" and self.graph.encoder == "transformer":
            name += "-T"
        return name + {"both": "", "plan": " (plan only)", "map": " (map only)"}[self.inputs]
