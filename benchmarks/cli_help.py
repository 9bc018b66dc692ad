"""Wall seconds of every entry point's `--help` (help must not wait for jax), against
the import of jax alone, median of `reps` fresh processes each.

    python benchmarks/cli_help.py [--reps 5]
"""

from __future__ import annotations

import dataclasses
import statistics
import subprocess
import sys
import time

from readjax.config import arg, guard, parse

ENTRY_POINTS = ("train_critic", "evaluate", "calibrate", "reproduce", "demo", "report", "replay")


@dataclasses.dataclass(frozen=True)
class Config:
    """--help wall time per entry point."""
    reps: int = arg(5, lo=1, help="fresh processes per command (the median is printed)")


def _median_seconds(cmd: list[str], reps: int) -> float:
    times = []
    for _ in range(reps):
        t0 = time.perf_counter()
        subprocess.run(cmd, check=True, capture_output=True)
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def main(argv=None) -> None:
    cfg = parse(Config, argv, description=__doc__.split("\n")[0])
    rows = [(f"python -m experiments.{e} --help", _median_seconds([sys.executable, "-m", f"experiments.{e}", "--help"],
                                                                  cfg.reps)) for e in ENTRY_POINTS]
    rows.append(("python -c 'import jax'", _median_seconds([sys.executable, "-c", "import jax"], cfg.reps)))
    print(f"| command | median wall s ({cfg.reps} runs) |\n|---|---|")
    for cmd, s in rows:
        print(f"| `{cmd}` | {s:.2f} |")


if __name__ == "__main__":
    guard(main)
