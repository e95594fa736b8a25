"""The Zenoh key space: ``<prefix>/<vehicle>/<topic>`` (docs/telemetry.md).

``prefix`` (default ``hil``, may have several chunks such as ``lab/hil``)
and ``vehicle`` (bench or vehicle id, one chunk) are plain key chunks: no
empty chunk, no wildcard or reserved characters (``* $ ? #``), no spaces.
"""
from __future__ import annotations

import re
from dataclasses import dataclass

DEFAULT_PREFIX = "hil"
DEFAULT_VEHICLE = "bench1"

# topic suffix -> who publishes it (the JSON schema has one $defs entry per topic)
TOPICS: dict[str, str] = {
    "state": "bridge",  # one per state sample (PlantPose + PlantMotion paired by counter)
    "command/traction": "bridge",  # every TractionCommand frame
    "command/steering": "bridge",  # every SteeringCommand frame
    "heartbeat": "bridge",  # every ControllerHeartbeat frame
    "status": "bridge",  # every PlantStatus frame
    "busload": "bridge",  # every closed bus-load window (busload.BusLoadMeter)
    "bridge/undecodable": "bridge",  # every frame the codec refused
    "bridge/stats": "bridge",  # bridge counters, periodically
    "controller/internals": "sink",  # every controller sample (never on the bus)
    "controller/trigger": "sink",  # every trigger event (a command frame sent)
    "controller/fault": "sink",  # controller latched a fault
    "run/metadata": "sink",  # scenario, controller, parameters (once, and on get)
    "run/summary": "sink",  # indices so far (periodically, and on get)
    "sink/stats": "sink",  # sink counters, periodically
    "car/truth": "sink",  # chain run: the car's ground truth at every controller sample
    "car/commands": "car side",  # chain run: every car-side cycle (car_commands.csv's row)
    "gateway/stats": "gateway",  # the gateway process's telemetry counters, periodically
}
# topic families: <family>/<Message>, one topic per message of the car's DBC (the
# schema's x-topic-families); published by the chain's car side, rate-bounded per message
TOPIC_FAMILIES: dict[str, str] = {
    "car_bus": "car side",  # the car's bus (opendbc bus 0), decoded with the car's DBC
    "adas_bus": "car side",  # its stock-ADAS side (bus 2), when the car has one
}

_CHUNK_RE = re.compile(r"^[A-Za-z0-9_.\-]+$")


def is_plain_chunk(value: str) -> bool:
    """One plain key chunk (what a vehicle id must be)."""
    return bool(_CHUNK_RE.match(value)) and len(value) <= 128


def check_chunks(value: str, what: str, allow_slash: bool) -> str:
    chunks = value.split("/") if allow_slash else [value]
    for chunk in chunks:
        if not _CHUNK_RE.match(chunk):
            raise ValueError(
                f"{what} {value!r} is not a plain zenoh key (letters, digits, '_', '.', '-'"
                f"{', chunks separated by /' if allow_slash else ''}; no wildcards)")
    return value


@dataclass(frozen=True)
class KeySpace:
    prefix: str = DEFAULT_PREFIX
    vehicle: str = DEFAULT_VEHICLE

    def __post_init__(self) -> None:
        check_chunks(self.prefix, "prefix", allow_slash=True)
        check_chunks(self.vehicle, "vehicle id", allow_slash=False)

    @property
    def base(self) -> str:
        return f"{self.prefix}/{self.vehicle}"

    def key(self, topic: str) -> str:
        check_chunks(topic, "topic", allow_slash=True)
        return f"{self.base}/{topic}"

    def topic_of(self, key: str) -> str | None:
        """Topic suffix of ``key`` under this base (None if not under it)."""
        head = self.base + "/"
        return key[len(head):] if key.startswith(head) else None

    @property
    def all(self) -> str:
        """Key expression of everything this bench publishes."""
        return f"{self.base}/**"


def split_key(key: str, prefix: str = DEFAULT_PREFIX) -> tuple[str, str] | None:
    """``(vehicle, topic)`` of ``<prefix>/<vehicle>/<topic>``, or None."""
    head = prefix + "/"
    if not key.startswith(head):
        return None
    rest = key[len(head):]
    vehicle, sep, topic = rest.partition("/")
    if not sep or not topic:
        return None
    return vehicle, topic
