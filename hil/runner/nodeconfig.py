"""A node process's configuration file: what the process engine hands each
child (``hil plant --config FILE``, likewise ``hil controller``, ``hil
gateway``, ``hil car``, ``hil record``) instead of a rebuilt command line.

One JSON file per node in the run folder (``node.<name>.json``)::

    {"node": "plant",                       # its role
     "run": {...},                          # the run's RunOptions, field by field
     "bus": {"interface": ..., ...},        # this node's (link) bus, python-can's config
     "car_buses": {"0": {...}, "2": {...}}, # gateway / car: opendbc bus number -> config
     "files": {"summary": ..., "applied": ..., "ready": ..., ...},
     "duration_s": null,                    # vehicle side, recorder: until stopped
     "tuning": {...},                       # its loop's remedies (LoopTuning)
     "fault": ..., "fault_seed": ...,       # its bus's faults (the gateway: car_fault too)
     "secoc": true}                         # authenticated: the key from $HIL_SECOC_KEY

The run's options travel whole (the node builds itself from them through
the same setup and builders as the in-process engines, so nothing is lost
or translated twice); ``run.node_options`` carries settings the project's
parts add (the controller's Zenoh sink) as they are. The link's SecOC key is
never written here: the engine hands it to the nodes in their environment
(``$HIL_SECOC_KEY``), and ``secoc`` says that the node must find it there.
Floats are written with ``repr``, so they cross exactly (JSON's ``Infinity``
and ``NaN`` as Python writes and reads them); a dataclass value (the command
limits, a plant override such as the steering actuator) is written with its
class, ``{"__dataclass__": "module:Class", ...fields}``, and only the
project's own classes are read back.
"""
from __future__ import annotations

import dataclasses
import importlib
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from hil.common.errors import UsageError
from hil.runner.options import RunOptions

#: RunOptions fields that are objects of the parent process, never shipped; the
#: SecOC key never goes into a file (the nodes read it from $HIL_SECOC_KEY)
NOT_SHIPPED = ("parts", "sink", "progress", "should_stop", "secoc_key")
#: packages whose dataclasses a config file may name
_TRUSTED = ("hil.", "controller_app.", "plant_emulator.")
_TAG = "__dataclass__"


class NodeConfigError(UsageError):
    """A node configuration file that cannot be read (one line)."""


def encode(value: Any) -> Any:
    """``value`` as JSON values (see the module doc)."""
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        cls = type(value)
        return {_TAG: f"{cls.__module__}:{cls.__qualname__}",
                **{f.name: encode(getattr(value, f.name)) for f in dataclasses.fields(value)
                   if f.init}}
    if isinstance(value, Path):
        return str(value)
    if isinstance(value, dict):
        return {str(k): encode(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [encode(v) for v in value]
    if value is None or isinstance(value, (bool, int, float, str)):
        return value
    raise TypeError(f"{type(value).__name__} cannot go into a node's config file")


def decode(value: Any) -> Any:
    if isinstance(value, dict):
        if _TAG in value:
            return _dataclass(value)
        return {k: decode(v) for k, v in value.items()}
    if isinstance(value, list):
        return [decode(v) for v in value]
    return value


def _dataclass(value: dict[str, Any]) -> Any:
    name = str(value[_TAG])
    module, _, qualname = name.partition(":")
    if not module.startswith(_TRUSTED):
        raise NodeConfigError(f"config names the class {name}, which is not the project's")
    try:
        cls: Any = importlib.import_module(module)
        for part in qualname.split("."):
            cls = getattr(cls, part)
    except (ImportError, AttributeError) as exc:
        raise NodeConfigError(f"config names the class {name}, which does not exist") from exc
    if not (isinstance(cls, type) and dataclasses.is_dataclass(cls)):
        raise NodeConfigError(f"config names {name}, which is not a dataclass")
    fields = {f.name: f for f in dataclasses.fields(cls)}
    kwargs = {}
    for key, item in value.items():
        if key == _TAG:
            continue
        if key not in fields:
            raise NodeConfigError(f"{name} has no field {key!r}")
        kwargs[key] = _as_field_type(fields[key], decode(item))
    return cls(**kwargs)


def _as_field_type(f: dataclasses.Field, value: Any) -> Any:
    """JSON has no tuples: a list goes back into a field declared as a tuple."""
    if isinstance(value, list) and "tuple" in str(f.type):
        return tuple(value)
    return value


def options_to_json(options: RunOptions) -> dict[str, Any]:
    """The shippable fields of ``options`` (all but :data:`NOT_SHIPPED`)."""
    return {f.name: encode(getattr(options, f.name)) for f in dataclasses.fields(RunOptions)
            if f.name not in NOT_SHIPPED}


def options_from_json(values: dict[str, Any]) -> RunOptions:
    fields = {f.name: f for f in dataclasses.fields(RunOptions)}
    kwargs: dict[str, Any] = {}
    for name, value in values.items():
        if name not in fields or name in NOT_SHIPPED:
            raise NodeConfigError(f"run options have no field {name!r}")
        value = _as_field_type(fields[name], decode(value))
        if name == "run_dir":
            value = Path(value)
        kwargs[name] = value
    return RunOptions(**kwargs)


@dataclass
class NodeConfig:
    """One node process's configuration (see the module doc)."""

    node: str  # plant | controller | gateway | car | recorder
    run: RunOptions = field(default_factory=RunOptions)
    bus: dict[str, Any] = field(default_factory=dict)  # the node's (link) bus
    car_buses: dict[int, dict[str, Any]] = field(default_factory=dict)  # opendbc number -> bus
    # summary, applied, ready, out, ... (None or "": not written)
    files: dict[str, str | Path | None] = field(default_factory=dict)
    duration_s: float | None = None  # vehicle side and recorder: None until stopped
    tuning: Any = None  # hil.common.rttuning.LoopTuning of its loop; None: node_tuning
    spin_s: float = 0.0  # busy-wait this long before each deadline [wall s]
    fault: str | None = None  # faults on its bus (hil.common.faultbus spec)
    fault_seed: int = 0
    car_fault: str | None = None  # the gateway: faults on its car bus (opendbc bus 0)
    car_fault_seed: int = 0
    # the link is authenticated: the node takes the SecOC key from $HIL_SECOC_KEY
    # (the engine's environment for it), never from this file
    secoc: bool = False

    def file(self, name: str) -> Path | None:
        value = self.files.get(name)
        return None if value in (None, "") else Path(value)

    def to_json(self) -> dict[str, Any]:
        return {"node": self.node, "run": options_to_json(self.run), "bus": encode(self.bus),
                "car_buses": {str(k): encode(v) for k, v in self.car_buses.items()},
                "files": {k: str(v) for k, v in self.files.items() if v is not None},
                "duration_s": self.duration_s,
                "tuning": None if self.tuning is None else self.tuning.as_dict(),
                "spin_s": self.spin_s, "fault": self.fault, "fault_seed": self.fault_seed,
                "car_fault": self.car_fault, "car_fault_seed": self.car_fault_seed,
                "secoc": self.secoc}

    @classmethod
    def from_json(cls, values: dict[str, Any]) -> NodeConfig:
        from hil.common.rttuning import LoopTuning

        known = {f.name for f in dataclasses.fields(cls)}
        unknown = set(values) - known
        if unknown:
            raise NodeConfigError(f"unknown key(s) {', '.join(sorted(unknown))}")
        try:
            return cls(
                node=str(values["node"]), run=options_from_json(values.get("run") or {}),
                bus=decode(values.get("bus") or {}),
                car_buses={int(k): decode(v) for k, v in (values.get("car_buses") or {}).items()},
                files={k: str(v) for k, v in (values.get("files") or {}).items()},
                duration_s=values.get("duration_s"),
                tuning=None if values.get("tuning") is None
                else LoopTuning.from_dict(values["tuning"]),
                spin_s=float(values.get("spin_s") or 0.0), fault=values.get("fault"),
                fault_seed=int(values.get("fault_seed") or 0),
                car_fault=values.get("car_fault"),
                car_fault_seed=int(values.get("car_fault_seed") or 0),
                secoc=bool(values.get("secoc", False)))
        except KeyError as exc:
            raise NodeConfigError(f"missing key {exc}") from None
        except (TypeError, ValueError) as exc:
            if isinstance(exc, NodeConfigError):
                raise
            raise NodeConfigError(str(exc).splitlines()[0]) from None

    def write(self, path: Path) -> Path:
        path.write_text(json.dumps(self.to_json(), indent=1) + "\n")
        return path

    @classmethod
    def load(cls, path: Path) -> NodeConfig:
        try:
            text = Path(path).read_text()
        except OSError as exc:
            raise NodeConfigError(f"cannot read {path}: {exc.strerror or exc}") from None
        try:
            values = json.loads(text)
        except ValueError as exc:
            raise NodeConfigError(f"{path} is not JSON: {exc}") from None
        if not isinstance(values, dict):
            raise NodeConfigError(f"{path}: a JSON object expected")
        return cls.from_json(values)
