"""The ``tridentnet`` command line, made from the commands' signatures and the components' configs.

Each command is a function with keyword-only, typed parameters and a docstring (``tridentnet.cli.data``,
``.learn``, ``.run``); its options are made from them by jsonargparse, the parser Lightning builds on. A parameter
typed with a config dataclass becomes a group of dotted options (``--loss.kl_weight 0.5``), a ``Literal`` a
choice, a ranged type (``tridentnet.cli.types``) a checked number. Every command also reads ``--config
FILE.yaml`` (an experiment written down) and writes its whole resolved config with ``--print-config``. Option
names take ``-`` or ``_`` alike (``--cache-dir`` is ``--cache_dir``). Every error is one line and exit 2.
"""

from __future__ import annotations

import dataclasses
import difflib
import errno
import importlib
import inspect
import os
import re
import sys
import typing
from collections.abc import Callable
from typing import Any, NoReturn, TypeVar

from tridentnet.errors import TridentError, one_line

F = TypeVar("F", bound=Callable[..., Any])

# (words) -> (module, function, help): the commands in the order `tridentnet --help` lists them
COMMANDS: dict[tuple[str, ...], tuple[str, str, str]] = {
    ("params",): ("data", "cmd_params", "parameter counts of the default models"),
    ("map", "info"): ("data", "cmd_map_info", "what an OSM file holds: drivable graph, signals, stops, crossings"),
    ("map", "semantic"): ("data", "cmd_map_semantic",
                          "the generated world's semantic map as a GeoTIFF or a PNG + world file"),
    ("route",): ("data", "cmd_route", "shortest drivable route between two points (lat,lon or node id)"),
    ("generate",): ("data", "cmd_generate", "a NominalScenes-like dataset from an OSM map"),
    ("town",): ("data", "cmd_town", "write a generated town as OSM XML (stop signs, signals, crossings)"),
    ("dataset", "info"): ("data", "cmd_dataset_info", "splits, segments, samples and skipped samples of a dataset"),
    ("dataset", "from-drives"): ("data", "cmd_dataset_from_drives",
                                 "a dataset from recorded drives (bags, CSV, GPX), an OSM map and a semantic map"),
    ("dataset", "fixture"): ("data", "cmd_dataset_fixture",
                             "write the small synthetic junction dataset (tests, demo)"),
    ("show",): ("data", "cmd_show", "draw a sample (and a checkpoint's predicted modes) as a PNG"),
    ("drive", "info"): ("data", "cmd_drive_info",
                        "what a recorded drive holds: a ROS 1/2 bag, a CSV or a GPX track, stream by stream"),
    ("train",): ("learn", "cmd_train", "train TridentNetV2 or the TridentNet baseline"),
    ("evaluate",): ("learn", "cmd_evaluate", "the paper's metrics for a checkpoint (or several) on a dataset split"),
    ("aggregate",): ("learn", "cmd_aggregate", "mean and spread over runs (seeds) of evaluation reports"),
    ("curves",): ("learn", "cmd_curves", "learning curves of training runs: where each plateaued, and a plot"),
    ("steps",): ("learn", "cmd_steps", "a run's steps: gradient spikes by module and loss term, and a plot"),
    ("predict",): ("run", "cmd_predict", "the modes and the chosen trajectory of one sample (JSON)"),
    ("import-weights",): ("run", "cmd_import_weights",
                          "the authors' published state_dict (.pth) as our model.safetensors"),
    ("export",): ("run", "cmd_export", "a model with its preprocessing as ONNX or TorchScript (dynamic batch)"),
    ("replay",): ("run", "cmd_replay", "a recorded or new drive through the online generator (10 Hz)"),
    ("drive-model",): ("run", "cmd_drive_model",
                       "closed loop: models and baselines drive a data set's test routes, scored in the true world"),
    ("bench",): ("run", "cmd_bench", "inference, training, loading and online speed on this machine"),
    ("experiment", "paper"): ("experiment", "cmd_experiment_paper",
                              "the paper's study (Tables 1 and 2) from its experiment files, resumable run by run"),
    ("experiment", "robustness"): ("experiment", "cmd_experiment_robustness",
                                   "trained models on the same test drives as one sensor knob worsens"),
}


def command(*, positional: tuple[str, ...] = (), aliases: dict[str, str] | None = None) -> Callable[[F], F]:
    """Mark a command's parameters given without an option name (``tridentnet dataset info DIR``) and the other
    names an option answers to (``--from`` for ``--start``)."""
    def mark(fn: F) -> F:
        fn.positional = positional  # type: ignore[attr-defined]
        fn.aliases = aliases or {}  # type: ignore[attr-defined]
        return fn
    return mark


class UsageError(TridentError):
    """A command line that cannot be parsed: one line on stderr, exit 2."""


def _parser_class() -> type:
    from jsonargparse import ArgumentParser

    class Parser(ArgumentParser):
        def error(self, message: str, *args: Any, **kwargs: Any) -> NoReturn:  # one line, not a usage block
            raise UsageError(_one_line(message, self))

    return Parser


def _dashed(text: str) -> str:
    """Option names as the docs write them: ``--sample_every`` -> ``--sample-every`` (both are accepted)."""
    return re.sub(r"--[a-z0-9_.]+", lambda m: m.group(0).replace("_", "-"), text)


def _shown(value: Any) -> str:
    """A default as a user would type it: no Python reprs."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, list | tuple):
        return ",".join(_shown(v) for v in value)
    return str(value)


def _help_formatter() -> type:
    """Help in the words the docs use: dashed option names, each option's one line, its default as it is typed;
    no Python types or reprs."""
    import argparse

    from jsonargparse import DefaultHelpFormatter

    class Help(DefaultHelpFormatter):
        def _get_help_string(self, action: argparse.Action) -> str:
            text = (action.help or "").strip()
            if getattr(action, "required", False):
                return f"{text} (required)".strip()
            default = action.default
            if default is not None and default is not argparse.SUPPRESS and default is not False \
                    and not isinstance(default, dict) and not isinstance(action, argparse._HelpAction) \
                    and "(default:" not in text:
                text = f"{text} (default: {_shown(default)})".strip()
            return text

        def _format_action_invocation(self, action: argparse.Action) -> str:
            return _dashed(super()._format_action_invocation(action))

        def _format_usage(self, *args: Any, **kwargs: Any) -> str:
            return _dashed(super()._format_usage(*args, **kwargs))

    return Help


_KINDS = {"int": "a whole number", "float": "a finite number", "bool": "true or false", "str": "text"}


def _one_line(message: str, parser: Any) -> str:
    """jsonargparse's message on one line, with option names as users type them and a hint for a near miss."""
    lines = [line.strip() for line in str(message).splitlines() if line.strip()]
    text = " ".join(lines[:2])
    if "Does not validate against any of the Union subtypes" in text:  # int | None: say what it takes
        given = next((line.split(":", 1)[1].strip() for line in lines if line.startswith("Given value:")), "?")
        kinds = next((line for line in lines if line.startswith("Subtypes:")), "")
        names = [n for n in re.findall(r"<class '(\w+)'>", kinds) if n != "NoneType"] or ["another value"]
        text = f"{lines[0]} expected {' or '.join(_KINDS.get(n, n) for n in names)}, got {given}"
    if text.startswith('Parser key "'):
        key, rest = text[len('Parser key "'):].split('"', 1)
        text = f"--{key}{rest}"
    text = re.sub(r"Expected a typing\.Literal\[(.*)\]\. Got value: (.*)",
                  lambda m: f"expected one of {m[1].replace(chr(39), '')}, got {m[2]}", text)
    text = re.sub(r"Expected a <class '(\w+)'>\. Got value: (.*)",
                  lambda m: f"expected {_KINDS.get(m[1], m[1])}, got {m[2]}", text)
    text = re.sub(r"Not of type (.+?): (\S+) does not conform to restriction .*", r"expected a \1, got \2", text)
    if text.startswith("unrecognized arguments:"):
        unknown = text.split(":", 1)[1].split()[0].split("=")[0]
        known = [o for a in parser._actions for o in a.option_strings if o.startswith("--")]
        tail = {o.rsplit(".", 1)[-1]: o for o in known}
        near = difflib.get_close_matches(unknown, known, n=1, cutoff=0.7) or \
            [tail[m] for m in difflib.get_close_matches(unknown.lstrip("-"), list(tail), n=1, cutoff=0.7)]
        if near:
            text += f"; did you mean {near[0]}?"
    return f"{text} (see {parser.prog} --help)"


def _option(token: str) -> str:
    """``--cache-dir=x`` -> ``--cache_dir=x``: option names take - or _ alike."""
    if not token.startswith("--") or token == "--":
        return token
    name, eq, value = token.partition("=")
    return "--" + name[2:].replace("-", "_") + eq + value


def _docs(fn: Callable[..., Any]) -> dict[str, str]:
    from docstring_parser import parse

    return {p.arg_name: p.description or "" for p in parse(fn.__doc__ or "").params}


def _flags(fn: Callable[..., Any], hints: dict[str, Any]) -> list[str]:
    """Parameters that are on/off switches: ``bool = False`` (``--force``, not ``--force true``)."""
    sig = inspect.signature(fn)
    return [n for n, p in sig.parameters.items() if hints.get(n) is bool and p.default is False]


def _lists(hints: dict[str, Any]) -> list[str]:
    """Parameters that take several values (``--checkpoint a b c``, as a shell glob gives them)."""
    return [n for n, h in hints.items() if typing.get_origin(h) is list
            or any(typing.get_origin(a) is list for a in typing.get_args(h))]


def field_comments(cls: type) -> dict[str, str]:
    """A dataclass's fields' comments (the ``# ...`` after a field, or the comment lines just above it), each
    cut to its first sentence: the options' one-line help."""
    try:
        lines = inspect.getsource(cls).splitlines()
    except (OSError, TypeError):
        return {}
    out: dict[str, str] = {}
    above: list[str] = []
    for line in lines[1:]:
        stripped = line.strip()
        if stripped.startswith("#"):
            above.append(stripped.lstrip("# ").strip())
            continue
        field = re.match(r"(\w+)\s*:[^=]*(=.*)?$", stripped.split("  #")[0].strip())
        if field and not stripped.startswith(("def ", "@", '"""')):
            text = stripped.split("  # ", 1)[1] if "  # " in stripped else " ".join(above)
            first = re.split(r"(?<=[a-z0-9)])[.;] ", text.strip(), maxsplit=1)[0].rstrip(".")
            if first:
                out[field.group(1)] = first
        above = []
    return out


def _group_help(parser: Any, fn: Callable[..., Any]) -> None:
    """Fill the help of a config group's options (``--trainer.epochs``) from their dataclass fields' comments."""
    hints = typing.get_type_hints(fn)

    def dataclass_of(path: list[str]) -> type | None:
        kind: Any = hints.get(path[0])
        for name in path[1:]:
            kind = typing.get_type_hints(kind).get(name) if dataclasses.is_dataclass(kind) else None
        kind = next((a for a in typing.get_args(kind) if dataclasses.is_dataclass(a)), kind)
        return kind if isinstance(kind, type) and dataclasses.is_dataclass(kind) else None

    for action in parser._actions:
        *group, name = str(action.dest).split(".")
        if not group or ((action.help or "").strip() and "Path to a configuration file" not in action.help):
            continue
        cls = dataclass_of(group)
        if cls is not None and (text := field_comments(cls).get(name)):
            action.help = text


def build_parser(words: tuple[str, ...]) -> tuple[Any, Callable[..., Any]]:
    """The parser of one command, made from its function, and the function."""
    from jsonargparse import ActionConfigFile

    module, name, help_text = COMMANDS[words]
    fn = getattr(importlib.import_module(f"tridentnet.cli.{module}"), name)
    hints = typing.get_type_hints(fn)
    hints.pop("return", None)
    positional: tuple[str, ...] = getattr(fn, "positional", ())
    flags, lists, docs = _flags(fn, hints), _lists(hints), _docs(fn)
    parser = _parser_class()(prog="tridentnet " + " ".join(words), description=help_text,
                             formatter_class=_help_formatter())
    parser.add_argument("--config", action=ActionConfigFile, help="read options from a YAML file (an experiment; "
                        "what --print-config writes); later options override it")
    parser.add_function_arguments(fn, as_positional=False, skip={*positional, *flags, *lists}, fail_untyped=True,
                                  as_group=False)
    signature = inspect.signature(fn)
    for param in (*positional, *flags, *(n for n in lists if n not in positional)):
        default = signature.parameters[param].default
        required = default is inspect.Parameter.empty
        kwargs: dict[str, Any] = {"help": docs.get(param, "")}
        if param in flags:
            kwargs.update(action="store_true")
        else:
            kwargs.update(nargs="+" if param in lists else None, type=str)
            if param in lists and param not in positional:  # --model a b, or --model a --model b: both kept
                kwargs.update(action="extend")
            if param not in positional:
                kwargs.update(required=required, default=None if required else default)
        parser.add_argument(param if param in positional else f"--{param}", **kwargs)
    _group_help(parser, fn)
    return parser, fn


def _configs(fn: Callable[..., Any], values: dict[str, Any]) -> dict[str, Any]:
    """The parsed values as the function's arguments: a config group built with ``from_dict`` (types and the ranges
    each field declares, errors naming the option)."""
    from tridentnet.config import from_dict

    hints = typing.get_type_hints(fn)
    out = {}
    for name, value in values.items():
        hint = hints.get(name)
        if isinstance(hint, type) and dataclasses.is_dataclass(hint) and isinstance(value, dict):
            try:
                value = from_dict(hint, value, name)
            except TridentError as err:
                raise UsageError(f"--{err}") from err
        out[name] = value
    return out


def _find_command(argv: list[str]) -> tuple[tuple[str, ...], list[str]]:
    for n in (2, 1):
        if tuple(argv[:n]) in COMMANDS:
            return tuple(argv[:n]), argv[n:]
    groups = sorted({w[0] for w in COMMANDS if len(w) == 2})
    if argv and argv[0] in groups:
        subs = ", ".join(w[1] for w in COMMANDS if w[0] == argv[0])
        raise UsageError(f"tridentnet {argv[0]}: choose one of {subs}")
    given = argv[0] if argv else ""
    names = sorted({w[0] for w in COMMANDS})
    raise UsageError(f"{'unknown command ' + repr(given) if given else 'no command given'}; choose one of "
                     f"{', '.join(names)} (see tridentnet --help)")


def _top_help() -> str:
    rows = [f"  {' '.join(w):<16} {h}" for w, (_, _, h) in COMMANDS.items()]
    return ("usage: tridentnet COMMAND [options]   (tridentnet COMMAND --help: its options)\n\n"
            "TridentNetV2: ego trajectories from a coarse OpenStreetMap plan and a local semantic map.\n\n"
            "commands:\n" + "\n".join(rows) + "\n\nEvery command reads --config FILE.yaml and writes its resolved "
            "config with --print-config;\na config group's options are dotted: --loss.kl_weight 0.5.\n")


def resolve(words: tuple[str, ...], rest: list[str]) -> tuple[Callable[..., Any], dict[str, Any]]:
    """Command ``words``'s function and its whole resolved config from option tokens ``rest``: the command's
    defaults, then a ``--config`` file and the options, then its own rules (train: the recipe's length)."""
    rest = [_option(t) for t in rest]
    parser, fn = build_parser(words)
    aliases: dict[str, str] = getattr(fn, "aliases", {})  # names the README shows, for a config group's option
    rest = [aliases.get(t.partition("=")[0], t.partition("=")[0]) + "".join(t.partition("=")[1:]) for t in rest]
    prepare = getattr(fn, "prepare", None)
    try:
        if prepare is not None:  # the command sets its defaults from what it was given (train: the recipe's)
            rest = prepare(parser, rest)
        cfg = parser.parse_args(rest)
    except RecursionError:  # PyYAML composes nested nodes recursively: a config 10^5 deep ends here
        raise UsageError("a --config file nested too deep to read (a train config is three levels deep)") from None
    values = {k: _plain(v) for k, v in cfg.as_dict().items() if k != "config"}
    rules = getattr(fn, "resolve", None)
    return fn, (rules(values) if rules is not None else values)


def _plain(value: Any) -> Any:
    """A parsed value as Python's own types: jsonargparse gives a range-checked number as an instance of a class
    it makes on the fly, which pickle cannot send to a worker process (a PicklingError in ``dataset fixture``)."""
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return type(value)(_plain(v) for v in value) if type(value) in (list, tuple) else [_plain(v) for v in value]
    for kind in (bool, int, float, str):
        if isinstance(value, kind):
            return kind(value) if type(value) is not kind else value
    return value


def run_resolved(fn: Callable[..., Any], values: dict[str, Any]) -> None:
    """Run a command on a resolved config (``resolve``): config groups built and range-checked first."""
    fn(**_configs(fn, values))


def dispatch(argv: list[str]) -> None:
    """Parse ``argv`` (without the program name) and run the command."""
    if not argv or argv[0] in ("-h", "--help"):
        if not argv:
            raise UsageError("no command given (see tridentnet --help)")
        print(_top_help(), end="")
        return
    words, rest = _find_command(argv)
    print_config = any(_option(t) == "--print_config" for t in rest)
    fn, values = resolve(words, [t for t in rest if _option(t) != "--print_config"])
    if print_config:
        import yaml

        print(yaml.safe_dump(values, sort_keys=False, default_flow_style=False), end="")
        return
    run_resolved(fn, values)


WRITE_ERRORS = {errno.ENOSPC, errno.EFBIG, errno.EDQUOT, errno.EACCES, errno.EPERM, errno.EROFS}


def write_error(err: OSError) -> str:
    """One line for a write the machine refused, naming the file and what to do."""
    where = f"{err.filename}: " if err.filename else ""
    advice = {errno.ENOSPC: "free space on its disk or write elsewhere",
              errno.EDQUOT: "free space under your quota or write elsewhere",
              errno.EFBIG: "the file-size limit (ulimit -f) was reached; raise it or write elsewhere",
              errno.EROFS: "that file system is read-only; write elsewhere"}.get(
        err.errno or 0, "choose a folder you may write (--out, --cache-dir, or $TRIDENTNET_CACHE for the cache)")
    return f"{where}{err.strerror or type(err).__name__}: {advice}"


def main(argv: list[str] | None = None) -> int:
    for stream in (sys.stdout, sys.stderr):  # a file name that is not UTF-8 prints as \x escapes, not a crash
        if hasattr(stream, "reconfigure"):
            stream.reconfigure(errors="backslashreplace")
    try:
        dispatch(list(sys.argv[1:] if argv is None else argv))
    except TridentError as err:
        print(f"tridentnet: error: {one_line(err.command_line())}", file=sys.stderr)
        return 2
    except OSError as err:  # the machine's refusal: a full disk, a file-size limit, a folder not ours to write
        if err.errno not in WRITE_ERRORS:
            raise
        print(f"tridentnet: error: {one_line(write_error(err))}", file=sys.stderr)
        return 2
    except RecursionError:  # a reader recursing on input nested without bound (the known ones are caught nearer)
        print("tridentnet: error: an input nested too deep to read; refused", file=sys.stderr)
        return 2
    except KeyboardInterrupt as err:
        print(f"tridentnet: interrupted{': ' + str(err) if str(err) else ''}", file=sys.stderr)
        return 130
    except BrokenPipeError:  # `tridentnet ... | head`: the reader left; no traceback at exit either
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 141
    return 0
