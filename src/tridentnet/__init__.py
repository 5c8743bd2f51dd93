"""TridentNetV2: ego trajectory generation from a coarse OpenStreetMap plan and a local semantic map.

The Python API is ``tridentnet.load``, ``tridentnet.read_sample`` and ``Model.predict`` (``tridentnet.api``).
The package follows the data flow: ``frames``/``semantic`` (conventions) -> ``data`` (datasets in the
authors' layout, targets, cache) -> ``models`` (TridentNetV2, TridentNet) -> ``metrics`` -> ``training``
(Lightning) -> ``cli``.
"""

from typing import TYPE_CHECKING

from tridentnet.errors import TridentError
from tridentnet.version import __version__

if TYPE_CHECKING:  # what the lazy names below are, for type checkers (at run time: imported on first use)
    from tridentnet.api import Model, Prediction, Sample, load, read_sample

__all__ = ["Model", "Prediction", "Sample", "TridentError", "__version__", "load", "read_sample"]


_API = ("load", "read_sample", "Model", "Sample", "Prediction")


def __getattr__(name: str) -> object:
    """``tridentnet.load`` / ``read_sample`` / ``Model`` ... (tridentnet.api), imported on first use so that
    ``import tridentnet`` stays light."""
    if name in _API:
        from tridentnet import api

        return getattr(api, name)
    raise AttributeError(f"module 'tridentnet' has no attribute {name!r}")
