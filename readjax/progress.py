"""The progress bar of a long phase (collection, training, rollouts, calibration, episodes): one
tqdm bar on stderr per phase, with its rate and ETA.

A bar is drawn only where someone is watching: the command's `--progress` is on and stderr is a
terminal, so CI logs and redirected output stay clean. READJAX_PROGRESS=1 draws it anyway (a log
that is tailed), READJAX_PROGRESS=0 never (commands without a --progress flag); `--progress
false` always wins.
"""

from __future__ import annotations

import os
import sys
from typing import Iterable

from tqdm import tqdm

ENV = "READJAX_PROGRESS"
_ON, _OFF = ("1", "true", "yes", "on"), ("0", "false", "no", "off")


def shown(enabled: bool = True) -> bool:
    """Whether a bar of a phase whose command asked for progress (`enabled`) is drawn."""
    if not enabled:
        return False
    forced = os.environ.get(ENV, "").strip().lower()
    if forced in _ON or forced in _OFF:
        return forced in _ON
    return sys.stderr.isatty()


def bar(desc: str, total: int | None = None, *, unit: str = "it", initial: int = 0, enabled: bool = True,
        iterable: Iterable | None = None) -> tqdm:
    """The phase's bar (also a context manager and, given `iterable`, an iterator over it); a
    disabled one costs nothing and prints nothing."""
    return tqdm(iterable, desc=desc, total=total, unit=unit, initial=initial, disable=not shown(enabled),
                file=sys.stderr, dynamic_ncols=True, mininterval=0.5)
