"""Rate-limited log lines for 100 Hz / 1 kHz loops (time passed in)."""
from __future__ import annotations

import logging


class RateLimitedLog:
    """At most one line per ``key`` every ``interval_s`` (of the caller's
    clock); lines suppressed in between are counted and reported with the
    next line that gets through."""

    def __init__(self, logger: logging.Logger, interval_s: float = 1.0) -> None:
        self.logger = logger
        self.interval_s = interval_s  # [s]
        self._last_s: dict[str, float] = {}
        self._suppressed: dict[str, int] = {}

    def log(self, level: int, key: str, now_s: float, message: str, *args: object) -> bool:
        last = self._last_s.get(key)
        if last is not None and now_s - last < self.interval_s:
            self._suppressed[key] = self._suppressed.get(key, 0) + 1
            return False
        suppressed = self._suppressed.pop(key, 0)
        self._last_s[key] = now_s
        if suppressed:
            message = message + " (%d similar lines suppressed)"
            args = (*args, suppressed)
        self.logger.log(level, message, *args)
        return True

    def warning(self, key: str, now_s: float, message: str, *args: object) -> bool:
        return self.log(logging.WARNING, key, now_s, message, *args)
