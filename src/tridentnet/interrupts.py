"""Ctrl-C that cannot be lost.

Python raises KeyboardInterrupt at whatever bytecode runs when SIGINT arrives; inside a ``__del__`` or a weakref
callback (a file being closed, a pool's bookkeeping, tensors being freed) it is printed and dropped, and a long
command went on as if nothing had happened. :class:`CtrlC` keeps Python's behaviour and also records the signal,
so that a long loop can raise again at its next safe point with :meth:`CtrlC.check`.
"""

from __future__ import annotations

import signal
import threading
from typing import Any


class CtrlC:
    """While installed (main thread only), SIGINT raises KeyboardInterrupt as usual and sets ``requested``."""

    def __init__(self) -> None:
        self.requested = False
        self._previous: Any = None

    def _handle(self, signum: int, frame: Any) -> None:
        self.requested = True
        signal.default_int_handler(signum, frame)  # raises KeyboardInterrupt here, as Python would

    def install(self) -> CtrlC:
        if self._previous is None and threading.current_thread() is threading.main_thread():
            self._previous = signal.signal(signal.SIGINT, self._handle)
        return self

    def check(self) -> None:
        """Raise KeyboardInterrupt if SIGINT arrived (and its first KeyboardInterrupt may have been lost)."""
        if self.requested:
            raise KeyboardInterrupt

    def restore(self) -> None:
        if self._previous is not None and threading.current_thread() is threading.main_thread():
            signal.signal(signal.SIGINT, self._previous)
            self._previous = None
