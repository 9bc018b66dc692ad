"""Typed dataclass configs that are also the command line (argparse generated from the fields).

Each field becomes ``--field-name``; its type, default, ``help`` and allowed range come from the
dataclass (`arg(default, lo=..., hi=...)`), so a default and its limits live in one place. A
config validates itself (`validate`, from its ``__post_init__``): a value out of range, or a
float that is NaN or infinite, is a `UserError` naming the flag and the range, whether it came
from the command line or from Python. `guard` runs a command's `main`: a user error is one line
on stderr and exit code 2 (``--debug`` keeps the traceback).
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import sys
import typing
from typing import Any, Callable, TypeVar

from readjax.errors import UserError

T = TypeVar("T")


def arg(default: Any = dataclasses.MISSING, *, lo: float | None = None, hi: float | None = None,
        lo_open: bool = False, help: str = " ") -> Any:
    """A config field with an allowed range [lo, hi] (lo excluded with `lo_open`); None stays allowed
    for Optional fields (it means "the task's default")."""
    return dataclasses.field(default=default, metadata={"lo": lo, "hi": hi, "lo_open": lo_open, "help": help})


def flag(name: str) -> str:
    return "--" + name.replace("_", "-")


def _num(x) -> str:
    return f"{x:,}" if isinstance(x, int) else f"{x:g}"


def _range_text(lo, hi, lo_open) -> str:
    if lo is not None and hi is not None:
        return f"in {'(' if lo_open else '['}{_num(lo)}, {_num(hi)}]"
    if lo is not None:
        return f"{'>' if lo_open else '>='} {_num(lo)}"
    return f"<= {_num(hi)}"


def validate(cfg: Any) -> None:
    """Check every numeric field of the dataclass `cfg` against its range; floats must be finite."""
    for f in dataclasses.fields(cfg):
        value = getattr(cfg, f.name)
        values = value if isinstance(value, (list, tuple)) else (value,)
        for v in values:
            if isinstance(v, bool) or not isinstance(v, (int, float)):
                continue
            if isinstance(v, float) and not math.isfinite(v):
                raise UserError(f"{flag(f.name)} must be a finite number, got {v}")
            lo, hi, lo_open = f.metadata.get("lo"), f.metadata.get("hi"), f.metadata.get("lo_open", False)
            if (lo is not None and (v < lo or (lo_open and v == lo))) or (hi is not None and v > hi):
                raise UserError(f"{flag(f.name)} must be {_range_text(lo, hi, lo_open)}, got {_num(v)}")


def _bool(text: str) -> bool:
    low = text.lower()
    if low in ("1", "true", "yes", "on"):
        return True
    if low in ("0", "false", "no", "off"):
        return False
    raise argparse.ArgumentTypeError(f"expected true/false, got {text!r}")


class _Parser(argparse.ArgumentParser):
    def error(self, message):       # one line, not the usage block
        raise UserError(f"{message} (see {self.prog} --help)")


def parse(cls: type[T], argv: list[str] | None = None, description: str | None = None) -> T:
    """Build `cls` from command-line arguments (sys.argv[1:] when argv is None)."""
    hints = typing.get_type_hints(cls)
    ap = _Parser(description=description or (cls.__doc__ or "").strip().split("\n")[0],
                 formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    for f in dataclasses.fields(cls):
        kind = hints[f.name]
        origin, args = typing.get_origin(kind), typing.get_args(kind)
        if origin is typing.Union and type(None) in args:      # Optional[X]
            kind = next(a for a in args if a is not type(None))
            origin, args = typing.get_origin(kind), typing.get_args(kind)
        default = f.default if f.default is not dataclasses.MISSING else (
            f.default_factory() if f.default_factory is not dataclasses.MISSING else None)
        help_text = f.metadata.get("help", " ")
        if f.metadata.get("lo") is not None or f.metadata.get("hi") is not None:
            help_text = f"{help_text.strip()} ({_range_text(f.metadata['lo'], f.metadata['hi'], f.metadata['lo_open'])})"
        opts: dict[str, Any] = dict(default=default, help=help_text)
        if origin in (list, tuple):
            opts.update(nargs="+", type=args[0])
        elif origin is typing.Literal:
            opts.update(choices=list(args), type=type(args[0]))
        elif kind is bool:
            opts.update(type=_bool, metavar="{true,false}")
        else:
            opts.update(type=kind)
        if default is None and f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
            opts["required"] = True
        ap.add_argument(flag(f.name), dest=f.name, **opts)
    ap.add_argument("--debug", action="store_true", help="show the traceback of an error")
    ns = vars(ap.parse_args(argv))
    ns.pop("debug")
    values = {k: (tuple(v) if isinstance(v, list) and typing.get_origin(hints[k]) is tuple else v)
              for k, v in ns.items()}
    cfg = cls(**values)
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


WANDB_MODES = ("offline", "online", "disabled")


def wandb_mode(flag_value: str, flag_name: str = "--wandb-mode") -> str:
    """$WANDB_MODE when set (it must be one of WANDB_MODES), else the flag's value; checked before
    any work, so a typo does not fail after minutes of collection. An empty WANDB_MODE (a shell
    leftover) is unset: it is removed from os.environ before wandb reads it (wandb refuses "")."""
    import os
    if os.environ.get("WANDB_MODE") == "":
        del os.environ["WANDB_MODE"]
    if "WANDB_MODE" not in os.environ:
        return flag_value
    mode = os.environ["WANDB_MODE"]
    if mode not in WANDB_MODES:
        raise UserError(f"the environment variable WANDB_MODE is {mode!r}; readjax runs wandb in one of "
                        f"{', '.join(WANDB_MODES)}: set WANDB_MODE to one of them, or unset it to use "
                        f"{flag_name} ({flag_value})")
    return mode
