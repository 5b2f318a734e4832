"""Rolling figures for diagnostics: a throttled logger, a window of samples with percentiles,
an event rate over a sliding window of time. ROS-free (nodes and cores alike use them).

Light at import time (numpy is imported on first use): ``nodes/common.py`` re-exports these
and is imported before a node installs its stop-signal handlers.
"""

from __future__ import annotations

import math
from typing import Any

__all__ = ["RateMeter", "StatsWindow", "ThrottledLog"]


class ThrottledLog:
    """Logs at most one message per ``period_s`` per key; counts what it suppressed.

    ``log(key, text, now_s[, level])`` returns True if it logged (``level``: ``"debug"``,
    ``"info"``, ``"warning"``, ``"error"``; default the constructor's). The next logged message
    of the key says how many were suppressed in between. ``now_s`` is any monotonic clock, s.
    """

    def __init__(self, logger: Any, period_s: float = 1.0, level: str = "warning") -> None:
        self._logger = logger
        self._period = float(period_s)
        self._level = level
        self._last: dict[str, float] = {}
        self._suppressed: dict[str, int] = {}

    def log(self, key: str, text: str, now_s: float, level: str | None = None) -> bool:
        last = self._last.get(key)
        if last is not None and now_s - last < self._period:
            self._suppressed[key] = self._suppressed.get(key, 0) + 1
            return False
        n = self._suppressed.pop(key, 0)
        if n and last is not None:  # suppressed ones always follow a logged one
            text = f"{text} (+{n} similar in the last {now_s - last:.1f} s)"
        # one call line per severity: rclpy's logger refuses a call site whose severity
        # changes between calls ("Logger severity cannot be changed between calls")
        lvl = level or self._level
        if lvl == "info":
            self._logger.info(text)
        elif lvl == "error":
            self._logger.error(text)
        elif lvl == "debug":
            self._logger.debug(text)
        else:
            self._logger.warning(text)
        self._last[key] = now_s
        return True


class StatsWindow:
    """Ring buffer of the last ``n`` float samples with percentiles (writer: one thread;
    readers copy). For per-cycle timing figures on /diagnostics."""

    def __init__(self, n: int) -> None:
        import numpy as np

        self.buf = np.zeros(max(1, int(n)))
        self.count = 0

    def add(self, v: float) -> None:
        self.buf[self.count % len(self.buf)] = v
        self.count += 1

    def stats(self) -> tuple[float, float, float]:
        """(p50, p99, max) over the window, or NaNs when empty."""
        import numpy as np

        n = min(self.count, len(self.buf))
        if n == 0:
            return (math.nan, math.nan, math.nan)
        a = self.buf[:n].copy()
        p50, p99 = np.percentile(a, (50, 99))
        return float(p50), float(p99), float(a.max())


class RateMeter:
    """Event rate over a sliding window of wall time, Hz (for diagnostics)."""

    def __init__(self, window_s: float = 2.0) -> None:
        self._window = float(window_s)
        self._events: list[float] = []
        self.total = 0

    def tick(self, now_s: float) -> None:
        self._events.append(now_s)
        self.total += 1
        if len(self._events) > 4096:
            self._trim(now_s)

    def _trim(self, now_s: float) -> None:
        lo = now_s - self._window
        i = 0
        while i < len(self._events) and self._events[i] < lo:
            i += 1
        del self._events[:i]

    def rate(self, now_s: float) -> float:
        """Events per second over the last window (0 when fewer than 2 events)."""
        self._trim(now_s)
        if len(self._events) < 2:
            return 0.0
        span = max(now_s - self._events[0], self._events[-1] - self._events[0])
        return (len(self._events) - 1) / span if span > 0 else 0.0
