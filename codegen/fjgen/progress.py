"""What a long step is doing, on stderr: one line updated in place on a terminal, plain lines
in a log.

A :class:`Progress` is the callback the design and the build are given (``progress(text)``); it
holds its own state, so two commands in one process each have theirs. On a terminal every
message replaces the previous one (``\\r``; a step's running count, the digits of a message, at
most every :attr:`Progress.tty_interval` seconds) and :meth:`Progress.close` clears the line;
elsewhere (a log, a pipe) a message is printed as a line
once the command has run :attr:`Progress.log_after` seconds (so quick commands print nothing):
each new step, and a step's running count (the digits of a message) at most every
:attr:`Progress.log_interval` seconds.
"""

from __future__ import annotations

import re
import shutil
import sys
import time
from collections.abc import Callable
from typing import TextIO


class Progress:
    """A progress callback writing to ``stream`` (default stderr); ``enabled=False`` (``-q``)
    makes it silent. ``clock`` is the time in seconds (injectable for tests)."""

    tty_interval = 0.1
    log_after = 3.0
    log_interval = 10.0

    def __init__(
        self,
        enabled: bool = True,
        stream: TextIO | None = None,
        prefix: str = "fjgen: ",
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.stream = sys.stderr if stream is None else stream
        self.enabled = enabled
        self.prefix = prefix
        self.clock = clock
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.started = clock()
        self._shown = -float("inf")  #: when the last message was written
        self._width = 0  #: characters of the line on the terminal
        self._step = ""  #: the last message written, its digits masked

    def __call__(self, text: str) -> None:
        if not self.enabled:
            return
        now = self.clock()
        line = self.prefix + text
        step = re.sub(r"\d+", "#", text)
        same = step == self._step
        if self.tty:
            if same and now - self._shown < self.tty_interval:
                return
            line = line[: max(20, shutil.get_terminal_size().columns - 1)]  # a wrapped line stays
            pad = max(0, self._width - len(line))
            self.stream.write("\r" + line + " " * pad)
            self._width = len(line) + pad
        else:
            if now - self.started < self.log_after or (same and now - self._shown < self.log_interval):
                return
            self.stream.write(f"{line} ({now - self.started:.0f} s)\n")
        self.stream.flush()
        self._step = step
        self._shown = now

    def close(self) -> None:
        """Clear the line on a terminal (other output may follow); nothing in a log."""
        if self.enabled and self.tty and self._width:
            self.stream.write("\r" + " " * self._width + "\r")
            self.stream.flush()
            self._width = 0
        self._shown = -float("inf")
        self._step = ""

    def __enter__(self) -> Progress:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
