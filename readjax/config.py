"""Typed dataclass configs that are also the command line (tyro).

Each field is ``--field-name``; tyro takes its help from the field's comment or docstring, shows
its default and lists a `Literal`'s choices. A field with an allowed range is `arg(default,
lo=..., hi=..., help=...)`: the range is stated in its help and checked by `validate` (from the
config's ``__post_init__``), so a value out of range, or a float that is NaN or infinite, is a
`UserError` naming the flag and the range, whether it came from the command line, a config file or
Python. Booleans take a value (``--progress false``), as they always have here.

`parse` adds ``--config FILE`` (YAML or JSON; keys are the field names; flags given beside it
override it) and ``--debug``; a bad command line is one `UserError` line, not tyro's box. `guard`
runs a command's `main`: a user error is one line on stderr and exit code 2 (``--debug`` keeps the
traceback).

A command's module imports what imports jax with `lazy_import`, so that ``--help`` (and its
config class) does not wait seconds for jax; tests/test_cli.py checks that none imports it.
"""

from __future__ import annotations

import contextlib
import dataclasses
import importlib
import io
import json
import math
import re
import sys
import typing
from pathlib import Path
from typing import Annotated, Any, Callable, Optional, TypeVar, Union

import tyro

from readjax.errors import UserError

T = TypeVar("T")
TRUE, FALSE = ("true", "1", "yes", "on"), ("false", "0", "no", "off")
CONFIG_HELP = "a YAML or JSON file of option values (keys: the option names with _, e.g. first_seed); flags override it"


def arg(default: Any = dataclasses.MISSING, *, help: str, lo: float | None = None, hi: float | None = None,
        lo_open: bool = False) -> Any:
    """A config field with help text and an allowed range [lo, hi] (lo excluded with `lo_open`);
    None stays allowed for Optional fields (it means "the task's default")."""
    if lo is not None or hi is not None:
        help = f"{help} ({range_text(lo, hi, lo_open)})"
    return dataclasses.field(default=default, metadata={"lo": lo, "hi": hi, "lo_open": lo_open, "help": help})


class lazy_import:
    """Module `name`, imported at its first attribute access (then as any import): the module-level
    name of a module that only a command's work needs, not its --help. Setting or deleting an
    attribute acts on the module, and `__dict__` is the module's (no instance dict: __slots__), so
    that a test's monkeypatch of `evaluate.episode.run_episode` is undone on the module."""

    __slots__ = ("_lazy_name",)

    def __init__(self, name: str):
        object.__setattr__(self, "_lazy_name", name)

    def __getattr__(self, attr: str):
        return getattr(importlib.import_module(self._lazy_name), attr)

    def __setattr__(self, attr: str, value) -> None:
        setattr(importlib.import_module(self._lazy_name), attr, value)

    def __delattr__(self, attr: str) -> None:
        delattr(importlib.import_module(self._lazy_name), attr)

    def __repr__(self) -> str:
        return f"<lazy_import {self._lazy_name!r}>"


def flag(name: str) -> str:
    return "--" + name.replace("_", "-")


def _num(x) -> str:
    return f"{x:,}" if isinstance(x, int) else f"{x:g}"


def range_text(lo, hi, lo_open: bool = False) -> str:
    if lo is not None and hi is not None:
        return f"in {'(' if lo_open else '['}{_num(lo)}, {_num(hi)}]"
    if lo is not None:
        return f"{'>' if lo_open else '>='} {_num(lo)}"
    return f"<= {_num(hi)}"


def validate(cfg: Any) -> None:
    """Check every numeric field of the dataclass `cfg` against its range; floats must be finite."""
    for f in dataclasses.fields(cfg):
        value = getattr(cfg, f.name)
        for v in value if isinstance(value, (list, tuple)) else (value,):
            if isinstance(v, bool) or not isinstance(v, (int, float)):
                continue
            if isinstance(v, float) and not math.isfinite(v):
                raise UserError(f"{flag(f.name)} must be a finite number, got {v}")
            lo, hi, lo_open = f.metadata.get("lo"), f.metadata.get("hi"), f.metadata.get("lo_open", False)
            if (lo is not None and (v < lo or (lo_open and v == lo))) or (hi is not None and v > hi):
                raise UserError(f"{flag(f.name)} must be {range_text(lo, hi, lo_open)}, got {_num(v)}")


# ------------------------------------------------------------------ the command line
def _to_bool(text: str) -> bool:
    if text.lower() in TRUE:
        return True
    if text.lower() in FALSE:
        return False
    raise ValueError(f"expected true or false, got {text!r}")


_REGISTRY = tyro.constructors.ConstructorRegistry()


@_REGISTRY.primitive_rule
def _bool_rule(info: tyro.constructors.PrimitiveTypeInfo):
    """``--flag true|false`` (also 1/0, yes/no, on/off, any case), as the commands always took."""
    if info.type is not bool:
        return None
    return tyro.constructors.PrimitiveConstructorSpec(
        nargs=1, metavar="{true,false}", instance_from_str=lambda args: _to_bool(args[0]),
        is_instance=lambda x: isinstance(x, bool), str_from_instance=lambda x: ["true" if x else "false"])


def _command(target: Any, bool_values: bool) -> type:
    """The parsed command: the config's flags at the top level, plus --config and --debug."""
    markers = (tyro.conf.arg(name=""),) + ((tyro.conf.FlagConversionOff,) if bool_values else ())
    return dataclasses.make_dataclass("Command", [
        ("cfg", Annotated[(target, *markers)]),
        ("config", Annotated[Optional[str], tyro.conf.arg(metavar="FILE"), tyro.conf.CascadeSubcommandArgs],
         dataclasses.field(default=None, metadata={"help": CONFIG_HELP})),
        ("debug", tyro.conf.CascadeSubcommandArgs[tyro.conf.FlagCreatePairsOff[bool]],
         dataclasses.field(default=False, metadata={"help": "show the traceback of an error"})),
    ], frozen=True)


def _config_file(argv: list[str]) -> str | None:
    for i, a in enumerate(argv):
        if a == "--config":
            return argv[i + 1] if i + 1 < len(argv) else None
        if a.startswith("--config="):
            return a.split("=", 1)[1]
    return None


def _read_config_file(path: str) -> dict:
    """The option values in a YAML (.yaml/.yml) or JSON file: one mapping of field names."""
    text = Path(path).read_text()
    if path.endswith((".yaml", ".yml")):
        import yaml
        try:
            values = yaml.safe_load(text)
        except yaml.YAMLError as e:
            raise UserError(f"--config {path} is not valid YAML: {' '.join(str(e).split())}") from None
    else:
        try:
            values = json.loads(text)
        except ValueError as e:
            raise UserError(f"--config {path} is not valid JSON: {e}") from None
    if not isinstance(values, dict):
        raise UserError(f"--config {path} holds no mapping of option names to values")
    return {str(k).replace("-", "_"): v for k, v in values.items()}


def _fits(value: Any, hint: Any) -> bool:
    """Whether a config file's `value` is one of the type `hint` (the field types configs use)."""
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if origin is Annotated:
        return _fits(value, args[0])
    if origin is Union:
        return any(_fits(value, a) for a in args)
    if origin is typing.Literal:
        return value in args
    if origin in (tuple, list):
        return isinstance(value, (list, tuple)) and all(_fits(v, args[0]) for v in value)
    if hint is type(None):
        return value is None
    if hint is float:
        return isinstance(value, (int, float)) and not isinstance(value, bool)
    if hint is int:
        return isinstance(value, int) and not isinstance(value, bool)
    return isinstance(value, hint)


def _defaults(cls: type[T], values: dict, path: str = "") -> T:
    """An instance of `cls` holding `values` (from a config file) over the fields' defaults,
    unvalidated: tyro's defaults. A required field without a value stays tyro.MISSING."""
    hints = typing.get_type_hints(cls, include_extras=True)
    names = [f.name for f in dataclasses.fields(cls)]
    unknown = [k for k in values if k not in names]
    if unknown:
        raise UserError(f"--config {path}: unknown option(s) {', '.join(map(repr, unknown))}; the options are "
                        f"{', '.join(names)}")
    out = object.__new__(cls)
    for f in dataclasses.fields(cls):
        if f.name in values:
            value = values[f.name]
            if not _fits(value, hints[f.name]):
                raise UserError(f"--config {path}: {f.name} is {value!r}, not a value of {flag(f.name)}")
            value = tuple(value) if isinstance(value, list) else value
        elif f.default is not dataclasses.MISSING:
            value = f.default
        elif f.default_factory is not dataclasses.MISSING:
            value = f.default_factory()
        else:
            value = tyro.MISSING
        object.__setattr__(out, f.name, value)
    return out


def _one_line(box: str) -> str:
    """tyro's error (a box on a terminal, ASCII rules elsewhere) as one line: its title and message,
    without the border, the "Perhaps you meant" hints and the "--help" footer."""
    segments, current = [], []
    for line in box.splitlines():
        line = line.strip(" │")
        if re.fullmatch(r"[-─]{3,}", line):
            segments, current = segments + [current], []     # a rule between the box's parts
        elif line.strip("╭╰╮╯─ "):
            current.append(line.strip("╭╰╮╯─ "))
    segments = [seg for seg in segments + [current] if seg]
    if not segments:
        return "invalid command line"
    title, *rest = segments[0]
    if not rest and len(segments) > 1 and not segments[1][0].startswith(("For full helptext", "Perhaps")):
        rest = segments[1]                                    # title, rule, message
    if rest and rest[0].lower().startswith(title.lower()):
        return " ".join(rest)                                 # "Unrecognized options: --x" under that title
    return f"{title}: {' '.join(rest)}" if rest else title


def _check_first_word(argv: list[str], field: str, names) -> None:
    """A subcommand that is no subcommand named as such (tyro would call it an unknown option)."""
    words = iter(argv)
    for word in words:
        if word == "--config":
            next(words, None)
        elif not word.startswith("-"):
            if word not in names:
                raise UserError(f"unknown {field.upper()} {word!r}: the first word is one of {', '.join(names)}")
            return


def _prog(cls: type) -> str:
    """The command as it is typed: `python -m experiments.evaluate` (the config's module, also when
    called from Python), or the script's name."""
    if cls.__module__ != "__main__":
        return f"python -m {cls.__module__}"
    spec = getattr(sys.modules.get("__main__"), "__spec__", None)
    if spec is not None and spec.name:
        return f"python -m {spec.name.removesuffix('.__main__')}"
    return Path(sys.argv[0]).name if sys.argv and sys.argv[0] else "the command"


def parse(cls: type[T], argv: list[str] | None = None, description: str | None = None, *,
          subcommands: tuple[str, dict[str, str]] | None = None, bool_values: bool = True,
          prog: str | None = None) -> T:
    """Build `cls` from command-line arguments (sys.argv[1:] when argv is None).

    `subcommands` = (field, {name: description}): the first word picks the field's value (each name
    a subcommand with its own --help). `bool_values` False: booleans are plain flags (--x / --no-x).
    `prog`: the command as usage and errors name it (a library config parsed by an entry point:
    `python -m experiments.evaluate`); default the config's module.
    """
    argv = list(sys.argv[1:] if argv is None else argv)
    path = _config_file(argv)
    values = _read_config_file(path) if path else {}
    if subcommands is None:
        command = _command(cls, bool_values)
        default = {"default": command(cfg=_defaults(cls, values, path))}
    else:
        field, names = subcommands
        _check_first_word(argv, field, names)
        command = _command(Union[tuple(Annotated[cls, tyro.conf.subcommand(
            name, default=_defaults(cls, {**values, field: name}, path), description=text)]
            for name, text in names.items())], bool_values)
        default = {}
    prog = prog or _prog(cls)
    err = io.StringIO()
    try:
        with contextlib.redirect_stderr(err):
            parsed = tyro.cli(command, prog=prog, args=argv, registry=_REGISTRY, **default,
                              description=description or (cls.__doc__ or "").strip().split("\n")[0])
    except SystemExit as e:
        if e.code in (0, None):
            raise
        raise UserError(f"{_one_line(err.getvalue())} (see {prog} --help)") from None
    sys.stderr.write(err.getvalue())
    cfg = parsed.cfg
    validate(cfg)
    return cfg


def guard(main: Callable[[list[str] | None], Any], argv: list[str] | None = None) -> Any:
    """Run a command's `main`. A user error (UserError, a missing or unreadable file, a SystemExit
    with a message) prints one line on stderr and exits with code 2; with --debug it is raised."""
    argv = sys.argv[1:] if argv is None else argv
    try:
        return main(argv)
    except (UserError, OSError) as e:
        if "--debug" in argv:
            raise
        text = str(e.args[0]) if isinstance(e, KeyError) and e.args else str(e)
        print(f"error: {' '.join(text.split())}", file=sys.stderr)
        raise SystemExit(2) from None
    except SystemExit as e:
        if isinstance(e.code, str):
            if "--debug" in argv:
                raise
            print(f"error: {' '.join(e.code.split())}", file=sys.stderr)
            raise SystemExit(2) from None
        raise
