"""The one exception family of the package: errors a user can cause (a bad path, a wrong layout, a checkpoint
of another kind, an argument out of range). The command line prints one as one line and exits 2."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Option:
    """An argument a message tells its reader to change, named in the reader's own terms: a Python caller reads
    the keyword (``force=True``, ``resume=PATH``), a command-line user the option (``--force``, ``--resume PATH``).
    The command line is made from the functions' signatures, so the two names are one name."""

    name: str  # the keyword argument, e.g. "fix_rate"
    value: str = ""  # what to pass, as a reader would write it ("HZ"); "" for a switch or for the name alone
    switch: bool = False  # a flag that takes no value: force=True / --force

    def python(self) -> str:
        return f"{self.name}=True" if self.switch else f"{self.name}={self.value}" if self.value else self.name

    def command_line(self) -> str:
        flag = "--" + self.name.replace("_", "-")
        return f"{flag} {self.value}" if self.value else flag


class TridentError(ValueError):
    """An error a user can cause (bad path, wrong layout, wrong checkpoint, a sample of the wrong shape); the CLI
    prints it as one line. A ``ValueError``, so that code catching a bad value the Python way catches it too.

    The message is text and ``Option`` parts: ``str(err)`` names each option as a Python caller passes it, and
    ``err.command_line()`` as the command line spells it, so library code never names a command-line flag."""

    def __init__(self, *parts: str | Option) -> None:
        self.parts = parts
        super().__init__("".join(p.python() if isinstance(p, Option) else p for p in parts))

    def command_line(self) -> str:
        """The message with each option spelled as the command line takes it."""
        if not self.parts:
            return str(self)
        return "".join(p.command_line() if isinstance(p, Option) else str(p) for p in self.parts)


MESSAGE_LIMIT = 2000  # characters of an error message shown; the rest is counted, not printed


def one_line(text: str, limit: int = MESSAGE_LIMIT) -> str:
    """``text`` as one safe line for a terminal: control characters (newlines, ANSI and OSC escapes, C1 codes,
    Unicode line separators, a byte-order mark) written as Python escapes, so a name read from a file can neither
    break the line nor drive the terminal; cut to ``limit`` characters, saying how many were left out."""
    shown = "".join(_escaped(ch) for ch in text[:limit])
    return shown + (f"... ({len(text) - limit:,} more characters)" if len(text) > limit else "")


def _escaped(ch: str) -> str:
    code = ord(ch)
    if ch == "\t":
        return " "
    if code < 0x20 or 0x7F <= code < 0xA0 or code in (0x2028, 0x2029, 0xFEFF, 0x200B, 0x202E, 0x2066, 0x2067,
                                                       0x2068, 0x2069, 0x202A, 0x202B, 0x202C, 0x202D):
        return ascii(ch)[1:-1]
    return ch
