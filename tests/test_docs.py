"""Docs that cannot drift: every `tridentnet ...` command line in the README and docs/*.md names a real command
and real options (checked against the command's own parser, without running it), and every Python snippet
compiles and imports names that exist. A broken example is shown to fail."""

from __future__ import annotations

import ast
import importlib
import re
import shlex
from pathlib import Path

import pytest

from tridentnet.cli import COMMANDS, _option, build_parser

ROOT = Path(__file__).resolve().parents[1]
DOCS = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
FENCE = re.compile(r"^```(\w*)\s*$")
INLINE = re.compile(r"`(tridentnet [^`]+)`")
SHELL_BREAKS = ("|", "&&", ";", ">", "2>", ">>", "2>&1", "||", "&")


def command_lines(text: str) -> list[tuple[int, str]]:
    """(line number, command) of every `tridentnet ...` in a shell block (continuations joined) or an inline
    code span."""
    out: list[tuple[int, str]] = []
    lines = text.splitlines()
    block: str | None = None
    i = 0
    while i < len(lines):
        line = lines[i]
        fence = FENCE.match(line.strip())
        if fence:
            block = None if block is not None else fence.group(1)
            i += 1
            continue
        if block is not None and block in ("", "bash", "sh", "console", "shell"):
            start, text_line = i + 1, line.strip().removeprefix("$ ")
            while text_line.endswith("\\") and i + 1 < len(lines):
                i += 1
                text_line = text_line[:-1] + " " + lines[i].strip()
            for piece in re.split(r"\s(?:&&|;|\|\|?)\s", text_line):
                piece = piece.strip()
                if piece.startswith("tridentnet "):
                    out.append((start, piece))
        elif block is None:
            out.extend((i + 1, m.group(1)) for m in INLINE.finditer(line))
        i += 1
    return out


def check_command(line: str) -> str | None:
    """Why ``line`` is not a command line the CLI takes (an unknown command or option), or None."""
    try:
        tokens = shlex.split(line.split(" #", 1)[0])
    except ValueError as err:
        return f"cannot split it ({err})"
    for k, token in enumerate(tokens):
        if token in SHELL_BREAKS:
            tokens = tokens[:k]
            break
    tokens = tokens[1:]
    if tokens and (tokens[0] in ("-h", "--help") or tokens[0].isupper()):  # the top help, or `tridentnet COMMAND`
        return None
    words = next((tuple(tokens[:n]) for n in (2, 1) if tuple(tokens[:n]) in COMMANDS), None)
    if words is None:
        return f"no command {' '.join(tokens[:2])!r}"
    parser, fn = build_parser(words)
    known = set(parser._option_string_actions)
    aliases: dict[str, str] = getattr(fn, "aliases", {})
    for token in tokens[len(words):]:
        if not token.startswith("--") or token == "--":
            continue
        name = _option(token).partition("=")[0]
        name = aliases.get(name, name)
        if name not in known and name not in ("--print_config",):
            return f"no option {token.partition('=')[0]} for tridentnet {' '.join(words)}"
    return None


def python_blocks(text: str) -> list[tuple[int, str]]:
    out: list[tuple[int, str]] = []
    body: list[str] = []
    lines, block, start = text.splitlines(), None, 0
    for i, line in enumerate(lines):
        fence = FENCE.match(line.strip())
        if fence and block is None:
            block, start, body = fence.group(1), i + 2, []
        elif fence:
            if block in ("python", "py"):
                out.append((start, "\n".join(body)))
            block = None
        elif block is not None:
            body.append(line)
    return out


def check_python(source: str) -> str | None:
    """Why a snippet does not hold (a syntax error, an import of something that is not there), or None."""
    try:
        tree = ast.parse(source)
    except SyntaxError as err:
        return f"does not compile: {err.msg} (line {err.lineno})"
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                if alias.name.split(".")[0] == "tridentnet":
                    try:
                        importlib.import_module(alias.name)
                    except ImportError as err:
                        return f"import {alias.name}: {err}"
        elif isinstance(node, ast.ImportFrom) and (node.module or "").split(".")[0] == "tridentnet":
            module = importlib.import_module(node.module or "")
            for alias in node.names:
                if not hasattr(module, alias.name):
                    try:
                        importlib.import_module(f"{node.module}.{alias.name}")
                    except ImportError:
                        return f"from {node.module} import {alias.name}: no such name"
        elif isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name) and node.value.id == "tridentnet" \
                and not hasattr(importlib.import_module("tridentnet"), node.attr):
            return f"tridentnet.{node.attr}: no such name"
    return None


def _cases() -> list[tuple[str, int, str, str]]:
    cases = []
    for path in DOCS:
        text = path.read_text(encoding="utf-8")
        cases += [(path.name, n, "command", line) for n, line in command_lines(text)]
        cases += [(path.name, n, "python", code) for n, code in python_blocks(text)]
    return cases


CASES = _cases()


def test_the_docs_have_examples_to_check() -> None:
    assert sum(kind == "command" for *_, kind, _ in CASES) >= 40
    assert any(kind == "python" for *_, kind, _ in CASES)


@pytest.mark.parametrize(("doc", "line", "kind", "text"), CASES, ids=[f"{d}:{n}" for d, n, *_ in CASES])
def test_every_example_in_the_docs_holds(doc: str, line: int, kind: str, text: str) -> None:
    why = check_command(text) if kind == "command" else check_python(text)
    assert why is None, f"{doc}:{line}: {why}\n  {text[:300]}"


def test_a_broken_example_is_caught() -> None:
    """The checks can fail: a flag that does not exist, a command that does not, a name the package lacks."""
    broken = ("Train it:\n\n```bash\ntridentnet train --data DATA \\\n  --no-such-flag 3\n```\n\n"
              "or `tridentnet trian --data DATA`.\n\n```python\nfrom tridentnet import lod\n```\n")
    commands = command_lines(broken)
    assert [n for n, _ in commands] == [4, 8]
    assert check_command(commands[0][1]) == "no option --no-such-flag for tridentnet train"
    assert check_command(commands[1][1]) == "no command 'trian --data'"
    assert check_command("tridentnet train --data DATA --trainer.epochs 3 --cache-dir C") is None
    (_, code), = python_blocks(broken)
    assert check_python(code) == "from tridentnet import lod: no such name"
    assert check_python("import tridentnet\nm = tridentnet.load('x')\n") is None


def test_every_relative_link_in_the_docs_resolves() -> None:
    """A page moved or renamed breaks no link: every relative link of the README, docs/ and results/ READMEs
    names a file or folder of the repository."""
    pages = [*DOCS, *sorted((ROOT / "results").glob("**/README.md"))]
    links = [(page, m.group(1)) for page in pages
             for m in re.finditer(r"\]\(([^)#\s]+)(?:#[^)]*)?\)", page.read_text(encoding="utf-8"))]
    broken = [f"{page.relative_to(ROOT)} -> {target}" for page, target in links
              if not target.startswith(("http://", "https://", "mailto:")) and not (page.parent / target).exists()]
    assert not broken, broken


@pytest.mark.parametrize("words", list(COMMANDS), ids=[" ".join(w) for w in COMMANDS])
def test_help_reads_well(words: tuple[str, ...]) -> None:
    """--help names options as the docs do (dashed), gives each a line of help, and shows no Python repr."""
    import contextlib
    import io

    parser, _ = build_parser(words)
    out = io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.suppress(SystemExit):
        parser.parse_args(["--help"])
    text = out.getvalue()
    assert not re.search(r"<function|<class|Literal\[|\(type: |NoneType|\bNone\b", text), text
    assert not re.search(r"--[a-z0-9.]*_[a-z0-9_.]*", text.replace("--print-config [=flags]", "")), text
    for action in parser._actions:
        if action.option_strings and action.dest not in ("help", "config", "print_config") \
                and "Path to a configuration file" not in (action.help or "") and not action.dest.endswith(".help"):
            assert (action.help or "").strip(), f"{' '.join(words)}: {action.option_strings[0]} has no help"
