"""Fault injection on the buses of a simulated-clock run: each named bus
through :class:`hil.common.faultbus.FaultInjectingBus` with its own seed,
pumped by the loop every step, and the summary of what was injected."""
from __future__ import annotations

from typing import Any


def inject(buses: dict[str, Any], specs: dict[str, tuple[str | None, int]]
           ) -> tuple[dict[str, Any], list[tuple[str, Any]]]:
    """``buses`` name -> bus; ``specs`` name -> (fault spec or None, seed).
    Returns the buses (wrapped where a spec is given) and the injectors."""
    wrapped = dict(buses)
    injectors = []
    for name, (spec, seed) in specs.items():
        if spec:
            from hil.common.faultbus import FaultInjectingBus

            wrapped[name] = FaultInjectingBus(buses[name], spec, None, seed=seed)
            injectors.append((name, wrapped[name]))
    return wrapped, injectors


def pump(injectors: list[tuple[str, Any]], now_s: float) -> None:
    for _, injector in injectors:
        injector.pump(now_s)


def summary(seed: int, injectors: list[tuple[str, Any]]) -> dict[str, Any]:
    return {"seed": seed, **{name: injector.summary() for name, injector in injectors}}
