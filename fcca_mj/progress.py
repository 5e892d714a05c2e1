"""Progress bars: tqdm's bar on a terminal, one plain line per interval in a log file or a pipe.

tqdm redraws its bar in place with carriage returns, and redraws it again after every `tqdm.write`
and on close; in a log each redraw is a new line, so the same count shows up several times. Off a
terminal `progress_bar` reports a count at most once, at most every `log_interval` seconds, each
report one whole line.
"""

from __future__ import annotations

import math
import sys
import time

from tqdm import tqdm

LOG_INTERVAL_S = 30.0
LOG_FORMAT = "{desc}: {n_fmt}/{total_fmt} {unit} ({percentage:.0f}%) [{elapsed}<{remaining}, {rate_fmt}{postfix}]"


def _is_terminal(stream) -> bool:
    try:
        return bool(stream.isatty())
    except (AttributeError, ValueError):  # no isatty, or a closed stream
        return False


def progress_bar(*, disable: bool = False, file=None, log_interval: float = LOG_INTERVAL_S, **kwargs) -> tqdm:
    """A tqdm bar on `file` (default: sys.stderr); keyword arguments as for tqdm."""
    stream = sys.stderr if file is None else file
    if disable or _is_terminal(stream):
        return tqdm(disable=disable, file=stream, **kwargs)
    kwargs.pop("dynamic_ncols", None)  # no terminal width to follow
    kwargs["mininterval"] = max(kwargs.get("mininterval", 0.0), log_interval)
    kwargs["maxinterval"] = max(kwargs.get("maxinterval", 10.0), log_interval)
    kwargs.setdefault("bar_format", LOG_FORMAT)
    return LogBar(file=_LogStream(stream), **kwargs)


class LogBar(tqdm):
    """A tqdm bar that shows each count at most once and at most every `mininterval` seconds.

    Its own updates honour mininterval already; this also holds for explicit `refresh()` and
    `set_postfix()` calls, and for tqdm's redraws after `tqdm.write`. The last count is always shown.
    """

    def __init__(self, *args, **kwargs):
        self._shown_n, self._shown_t = None, -math.inf
        super().__init__(*args, **kwargs)

    def display(self, msg=None, pos=None):
        if msg is None:  # a report, not an erasure
            last = self.disable or self.n == self.total  # tqdm.close sets disable before its final display
            now = time.monotonic()
            if self.n == self._shown_n or (not last and now - self._shown_t < self.mininterval):
                return True
            self._shown_n, self._shown_t = self.n, now
        return super().display(msg, pos)


class _LogStream:
    """The text stream under a LogBar: each '\\r' + status tqdm writes becomes one line; erasures are dropped."""

    def __init__(self, stream):
        self.stream = stream

    def write(self, text: str) -> None:
        for part in text.split("\r"):
            line = part.rstrip()
            if line:
                self.stream.write(line + "\n")

    def flush(self) -> None:
        self.stream.flush()
