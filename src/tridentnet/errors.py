"""The one exception family of the package: errors a user can cause (a bad path, a wrong layout, a checkpoint
of another kind, an argument out of range). The command line prints one as one line and exits 2."""

from __future__ import annotations


class TridentError(ValueError):
    """An error a user can cause (bad path, wrong layout, wrong checkpoint, a sample of the wrong shape); the CLI
    prints it as one line. A ``ValueError``, so that code catching a bad value the Python way catches it too."""
