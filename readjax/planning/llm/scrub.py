"""The one API-key scrubber: every text a backend returns, stores or prints passes through it.

`Scrubber(secret)` replaces the key and every piece of it at least `MIN_FRAGMENT` (8) characters
long with `MASK`, wherever it appears: a server that echoes the key in an answer, an error body
that quotes the key's first 40 characters, a key cut off at the end of a capped answer.

Why 8: a piece shorter than that tells an attacker almost nothing (at most 7 of a key's 40 to
160 random characters), while ordinary text practically never contains 8 characters in a row
of a random key. The only matches in practice are fixed prefixes like ``sk-proj-``, and masking
those does no harm.

Short keys: a key of 4 to 7 characters is only masked where the whole key is a word on its own
(not inside a longer word), so a key "EMPTY" does not change "EMPTYING". A key of fewer than 4
characters is not masked at all: it protects nothing, and masking it would eat ordinary words.
Placeholder keys the backend makes up itself for local servers ("not-needed") are no secret:
they get `Scrubber(None)`, which changes nothing.

What it cannot do: a server that has the key (it does: the key is sent to it) can hand it back
transformed (reversed, base64, split by spaces); only plain copies of the key are found.
"""

from __future__ import annotations

import re

MIN_FRAGMENT = 8    # pieces of a key at least this long are masked
MIN_SECRET = 4      # shorter keys are not masked at all (see the module docstring)
MASK = "***"


class Scrubber:
    def __init__(self, secret: str | None):
        secret = secret or ""
        self._grams: frozenset[str] = frozenset()
        self._word: re.Pattern | None = None
        if len(secret) >= MIN_FRAGMENT:
            self._grams = frozenset(secret[i:i + MIN_FRAGMENT] for i in range(len(secret) - MIN_FRAGMENT + 1))
        elif len(secret) >= MIN_SECRET:
            self._word = re.compile(rf"(?<![A-Za-z0-9]){re.escape(secret)}(?![A-Za-z0-9])")

    def __bool__(self) -> bool:
        """Whether it masks anything at all."""
        return bool(self._grams) or self._word is not None

    def __repr__(self) -> str:      # never the key
        return f"Scrubber({'active' if self else 'inactive'})"

    def __call__(self, text: str | None) -> str | None:
        if not text or not self:
            return text
        if self._word is not None:
            return self._word.sub(MASK, text)
        # Every window of MIN_FRAGMENT characters that is a piece of the key is masked; overlapping
        # or touching windows merge into one masked run. Their union is exactly the union of all
        # occurrences of pieces of length >= MIN_FRAGMENT.
        k, grams, runs = MIN_FRAGMENT, self._grams, []
        for i in range(len(text) - k + 1):
            if text[i:i + k] in grams:
                if runs and i <= runs[-1][1]:
                    runs[-1][1] = i + k
                else:
                    runs.append([i, i + k])
        if not runs:
            return text
        out, at = [], 0
        for start, end in runs:
            out += [text[at:start], MASK]
            at = end
        out.append(text[at:])
        return "".join(out)


NO_SECRET = Scrubber(None)
