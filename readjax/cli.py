"""Typed dataclass configs that are also the command line (argparse generated from the fields).

Each field becomes ``--field-name``; its type, default and the comment-free ``help`` metadata
come from the dataclass, so a default lives in exactly one place.
"""

from __future__ import annotations

import argparse
import dataclasses
import typing
from typing import Any, TypeVar

T = TypeVar("T")


def _bool(text: str) -> bool:
    low = text.lower()
    if low in ("1", "true", "yes", "on"):
        return True
    if low in ("0", "false", "no", "off"):
        return False
    raise argparse.ArgumentTypeError(f"expected true/false, got {text!r}")


def parse(cls: type[T], argv: list[str] | None = None, description: str | None = None) -> T:
    """Build `cls` from command-line arguments (sys.argv[1:] when argv is None)."""
    hints = typing.get_type_hints(cls)
    ap = argparse.ArgumentParser(description=description or (cls.__doc__ or "").strip().split("\n")[0],
                                 formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    for f in dataclasses.fields(cls):
        kind = hints[f.name]
        origin, args = typing.get_origin(kind), typing.get_args(kind)
        if origin is typing.Union and type(None) in args:      # Optional[X]
            kind = next(a for a in args if a is not type(None))
            origin, args = typing.get_origin(kind), typing.get_args(kind)
        default = f.default if f.default is not dataclasses.MISSING else (
            f.default_factory() if f.default_factory is not dataclasses.MISSING else None)
        opts: dict[str, Any] = dict(default=default, help=f.metadata.get("help", " "))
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
        ap.add_argument("--" + f.name.replace("_", "-"), dest=f.name, **opts)
    ns = ap.parse_args(argv)
    values = {k: (tuple(v) if isinstance(v, list) and typing.get_origin(hints[k]) is tuple else v)
              for k, v in vars(ns).items()}
    return cls(**values)
