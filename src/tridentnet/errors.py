"""The one exception family of the package: errors a user can cause (a bad path, a wrong layout, a checkpoint
of another kind, an argument out of range). The command line prints one as one line and exits 2."""

from __future__ import annotations


class TridentError(Exception):
    """An error a user can cause (bad path, wrong layout, wrong checkpoint); the CLI prints it as one line."""
