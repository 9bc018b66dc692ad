"""The progress bar: silent when a command turns it off or stderr is not a terminal (CI logs),
drawn with its rate and ETA when READJAX_PROGRESS=1 forces it or stderr is a terminal."""

import io
import re
import sys

import pytest

from readjax import progress


class _Terminal(io.StringIO):
    def isatty(self):
        return True


def _run(steps: int = 5, **kw) -> None:
    with progress.bar("phase", steps, unit="step", **kw) as bar:
        for _ in range(steps):
            bar.update()


RATE_ETA = re.compile(r"phase: 100%.*5/5 \[\d\d:\d\d<\d\d:\d\d, +[\d.]+ ?step/s\]")


def test_silent_when_stderr_is_not_a_terminal(capsys, monkeypatch):
    monkeypatch.delenv(progress.ENV, raising=False)
    _run()
    assert progress.bar("phase", iterable=range(3), enabled=True).disable
    assert capsys.readouterr().err == ""


def test_silent_when_disabled_even_on_a_terminal_or_forced(monkeypatch):
    for forced in (None, "1"):
        term = _Terminal()
        monkeypatch.setattr(sys, "stderr", term)
        if forced:
            monkeypatch.setenv(progress.ENV, forced)
        _run(enabled=False)
        assert term.getvalue() == ""


def test_forced_on_shows_rate_and_eta(capsys, monkeypatch):
    monkeypatch.setenv(progress.ENV, "1")
    _run()
    err = capsys.readouterr().err
    assert RATE_ETA.search(err), err


@pytest.mark.parametrize("forced, drawn", [(None, True), ("0", False)])
def test_terminal_draws_unless_forced_off(monkeypatch, forced, drawn):
    monkeypatch.delenv(progress.ENV, raising=False)
    if forced:
        monkeypatch.setenv(progress.ENV, forced)
    term = _Terminal()
    monkeypatch.setattr(sys, "stderr", term)
    assert list(progress.bar("phase", iterable=range(5), unit="step")) == list(range(5))
    assert bool(RATE_ETA.search(term.getvalue())) == drawn, term.getvalue()
