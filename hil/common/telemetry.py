"""Telemetry sink interface: where the processes put what never goes on the bus.

A sink's ``publish`` must never block the caller's control loop: real
sinks queue and drop (counting the drops). ``NullSink`` is the default
when Zenoh is off; ``MemorySink`` is the in-memory fake for tests.
"""
from __future__ import annotations

from typing import Any, Protocol


class TelemetrySink(Protocol):
    def publish(self, topic: str, payload: dict[str, Any]) -> None:
        """Queue ``payload`` (JSON-serialisable) under ``topic`` (a key
        suffix such as ``"controller/internals"``); never blocks."""

    def close(self) -> None:
        """Flush what can be flushed quickly and release resources."""


class NullSink:
    """Discards everything (telemetry off)."""

    def publish(self, topic: str, payload: dict[str, Any]) -> None:
        return None

    def close(self) -> None:
        return None


class MemorySink:
    """Keeps every sample in order: the fake for tests."""

    def __init__(self) -> None:
        self.samples: list[tuple[str, dict[str, Any]]] = []

    def publish(self, topic: str, payload: dict[str, Any]) -> None:
        self.samples.append((topic, dict(payload)))

    def by_topic(self, topic: str) -> list[dict[str, Any]]:
        return [payload for name, payload in self.samples if name == topic]

    def close(self) -> None:
        return None
