"""Progress on stderr, for a person at a terminal and for a log alike.

On a terminal a tqdm bar redraws in place.  Elsewhere (a log file, a pipe, CI) its carriage
returns would be noise, so plain lines are written instead: one when a 10 % mark is passed
and at least 10 s have gone by since the start or the previous line.  A command shorter than
10 s writes none (its result line says what it did), a long one at most one line per 10 s and
ten in all, each saying how far it is and about how long is left at the pace so far.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable
from typing import Any, TextIO

#: A plain line at most this often, and only at a 10 % mark.
LINE_EVERY_S = 10.0
MARKS = 10


class Progress:
    """``update(amount)`` as work is done, out of ``total``; a context manager."""

    def __init__(self, total: float, desc: str, unit: str = "step", enabled: bool = True,
                 terminal: bool | None = None, stream: TextIO | None = None,
                 clock: Callable[[], float] = time.monotonic, **bar: Any) -> None:
        self.stream = stream or sys.stderr
        self.total, self.desc, self.unit = float(total), desc, unit
        self.done = 0.0
        self.clock = clock
        self.start = self.last = clock()
        self.mark = 0  # the last 10 % mark written
        terminal = self.stream.isatty() if terminal is None else terminal
        self.plain = enabled and not terminal
        self.bar = None
        if enabled and terminal:
            from tqdm import tqdm

            options = {"unit": unit, "leave": False, **bar}
            self.bar = tqdm(total=total, desc=desc, file=self.stream, **options)

    def update(self, amount: float, note: str = "") -> None:
        self.done += amount
        if self.bar is not None:
            if note:
                self.bar.set_postfix_str(note, refresh=False)
            self.bar.update(amount)
        if not self.plain or self.total <= 0:
            return
        share = min(self.done / self.total, 1.0)
        mark = int(share * MARKS + 1e-9)
        now = self.clock()
        if mark > self.mark and now - self.last >= LINE_EVERY_S:
            self.mark, self.last = mark, now
            elapsed = now - self.start
            left = elapsed * (1.0 - share) / share if share > 0 else float("nan")
            what = note or f"{self.done:g}/{self.total:g} {self.unit}s"
            self.stream.write(f"{self.desc}: {100 * share:.0f} % ({what}), {elapsed:.0f} s, "
                              f"about {left:.0f} s left\n")
            self.stream.flush()

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()

    def __enter__(self) -> Progress:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
