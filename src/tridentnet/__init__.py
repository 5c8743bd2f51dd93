"""TridentNetV2: ego trajectory generation from a coarse OpenStreetMap plan and a local semantic map.

The package follows the data flow: ``frames``/``semantic`` (conventions) -> ``data`` (datasets in the
authors' layout, targets, cache) -> ``models`` (TridentNetV2, TridentNet) -> ``metrics`` -> ``training``
(Lightning) -> ``cli``.
"""

__version__ = "0.1.0"


class TridentError(Exception):
    """An error a user can cause (bad path, wrong layout, wrong checkpoint); the CLI prints it as one line."""
