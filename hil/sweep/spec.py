"""The sweep file (TOML) and its expansion into runs.

    name = "remark2-round"
    scenarios = ["round"]              # names of reference.SCENARIOS (lane-change, ...) | FILE.csv
    controllers = ["et-acc"]           # any name make_controller knows
    perturbations = 7                  # runs per point: ψ(0) + k·perturbation_rad, k = -3..3
    # engines = ["offline"]            # offline (hil/simulation/) | bus (the embedded HIL run)
    # perturbation_rad = 1e-9, duration_s = (the scenario's), plant_dt_s = 0.001,
    # quantise = false, bus_bits = "exact",
    # perturb_link_seed = false        # true: run k also uses link seed + (k - k_min)

    [fixed]                            # one value for every run
    "law.trigger_mode" = "event"
    [grid]                             # the cartesian product of the axes
    "law.a_r" = [0.05, 0.1, 0.2]
    "plant.mass_kg" = { scale = [0.8, 1.0, 1.2] }     # × the default
    [oneway]                           # each axis alone, the others at their first value
    "link.drop_rate" = [0.0, 0.01, 0.05]
    "link.delay_s" = [0.0, 0.002]
    [random]                           # a seeded random sample, crossed with the grid
    samples = 40
    seed = 1
    include_nominal = true             # plus one point with every random parameter at its default
    "plant.cornering_front_npr" = { scale_uniform = [0.8, 1.2] }
    [[cases]]                          # named points, crossed with grid and random
    label = "L_s = 2 m"
    "law.distance_sat_m" = 2.0
    [plots]                            # optional; chosen from the axes when absent
    colour = "law.b_r"                 # colour of the Pareto points
    heatmap = ["law.a_r", "law.b_r"]   # a 2-D grid as heat maps
    x = "link.drop_rate"               # medians and ranges against one axis
    box = true                         # box plots over the random sample

Engines: ``offline`` runs :func:`hil.simulation.simulator.simulate`; ``bus`` runs
the embedded HIL engine (plant emulator, controller node and recorder on a
private virtual CAN channel, simulated clock) with the ``link.*`` parameters
as fault injection on the controller's command frames (:mod:`hil.sweep.bus`);
``car`` runs an emulated car through its opendbc port, the link modelled
(the embedded chain of ``hil run --car``, :mod:`hil.sweep.car`), with the
``car.*`` parameters.
Points are scenario × controller × engine × cases × grid × one-way × random.

Parameters are ``KIND.NAME`` (:mod:`hil.sweep.kinds`); inside a section a table
named after a kind groups them (``[grid.law]`` then ``a_r = [...]``). Grid
values are a list, ``{linspace = [start, stop, n]}``, ``{logspace = [start,
stop, n]}`` (geometric, start and stop are values) or ``{scale = [...]}``
(factors of the default); random ones ``{uniform = [lo, hi]}``,
``{loguniform = [lo, hi]}``, ``{scale_uniform = [lo, hi]}`` or ``{choice =
[...]}``, drawn from ``numpy.random.default_rng(seed)`` sample by sample, in
the order the parameters are written.

Every mistake is a :class:`SpecError` with a one-line message; every point is
built (controller parameters, VehicleParams, LinkParams) before any run
starts, so a bad value is found at once.
"""
from __future__ import annotations

import dataclasses
import hashlib
import itertools
import json
import math
import tomllib
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from controller_app.law.reference import SCENARIOS, ScenarioError, get_scenario
from hil.common.errors import UsageError
from hil.simulation.simulator import CONTROL_PERIOD_S
from hil.sweep.kinds import (
    ALWAYS_RESOLVED,
    KINDS,
    coerce,
    field_info,
    known_controllers,
    split_name,
)

BUS_BITS_MODES = ("exact", "worst", "nostuff")
ENGINES = ("offline", "bus", "car")
#: the parameter kinds each engine can set (the bus engine's plant emulator runs
#: Table 1's vehicle: ``hil.runner.options.RunOptions`` takes no vehicle parameters;
#: the car engine runs an emulated car, ``car.*``: hil.sweep.car)
ENGINE_KINDS = {"offline": ("law", "plant", "link"), "bus": ("law", "link"),
                "car": ("law", "car")}
TOP_KEYS = ("name", "description", "scenarios", "controllers", "engines", "perturbations",
            "perturbation_rad", "perturb_link_seed", "duration_s", "plant_dt_s", "quantise",
            "bus_bits", "fixed", "grid", "oneway", "random", "cases", "plots")
GRID_FORMS = ("linspace", "logspace", "scale")
# bounds that keep a typo from asking for more than any machine can hold or run
MAX_AXIS_VALUES = 10_000  # values of one linspace/logspace axis
MAX_RANDOM_SAMPLES = 100_000  # [random] samples
MAX_PERTURBATIONS = 1_000  # runs per point
# ψ(0) offset step: beyond it a run starts elsewhere, it is no perturbation [rad]
MAX_PERTURBATION_RAD = 0.01
MAX_DURATION_S = 3600.0  # scenario time of one run [s]
MAX_RUNS = 1_000_000  # runs of one sweep
SAMPLE_PERIOD_S = CONTROL_PERIOD_S  # the simulator's control sample period (the law's) [s]
RANDOM_FORMS = ("uniform", "loguniform", "scale_uniform", "choice")
PLOT_KEYS = ("colour", "heatmap", "x", "box")
METRICS_START_S = 5.0  # SimulationResult.metrics(): the indices of (72) from 5 s


class SpecError(UsageError):
    """A sweep file that cannot be run (one-line message)."""


@dataclass(frozen=True)
class Scale:
    """A value given as a factor of the parameter's default."""

    factor: float


@dataclass(frozen=True)
class RandomAxis:
    name: str  # KIND.NAME
    form: str  # one of RANDOM_FORMS
    args: tuple


@dataclass(frozen=True)
class SweepSpec:
    name: str
    scenarios: tuple[str, ...]
    controllers: tuple[str, ...]
    description: str = ""
    engines: tuple[str, ...] = ("offline",)
    perturbations: int = 1
    perturbation_rad: float = 1e-9
    perturb_link_seed: bool = False  # run k also draws its losses from link seed + (k - k_min)
    duration_s: float | None = None
    plant_dt_s: float = 0.001
    quantise: bool = False
    bus_bits: str = "exact"
    fixed: dict[str, Any] = field(default_factory=dict)
    grid: dict[str, tuple] = field(default_factory=dict)
    oneway: dict[str, tuple] = field(default_factory=dict)  # varied one at a time
    random_samples: int = 0
    random_seed: int = 0
    include_nominal: bool = False
    random_axes: tuple[RandomAxis, ...] = ()
    cases: tuple[tuple[str, dict[str, Any]], ...] = ()
    plots: dict[str, Any] = field(default_factory=dict)
    source: str = ""

    @property
    def swept(self) -> tuple[str, ...]:
        """Names that vary between points, in spec order."""
        names: dict[str, None] = {}
        for _, values in self.cases:
            names.update(dict.fromkeys(values))
        names.update(dict.fromkeys(self.grid))
        names.update(dict.fromkeys(self.oneway))
        names.update(dict.fromkeys(a.name for a in self.random_axes))
        return tuple(names)


@dataclass(frozen=True)
class Point:
    index: int
    scenario: str
    controller: str
    label: str
    values: dict[str, Any]  # KIND.NAME -> value (fixed and swept), as given after scaling
    overrides: dict[str, dict[str, Any]]  # kind -> {name: value}
    nominal: bool = False  # the include_nominal point of a random sample
    engine: str = "offline"
    oneway: str = ""  # the one-way axis this point varies ("": none)


@dataclass(frozen=True)
class RunTask:
    """Everything a worker needs for one run (small and picklable)."""

    key: str
    scenario: str
    controller: str
    overrides: dict[str, dict[str, Any]]
    psi0_offset_rad: float
    duration_s: float | None
    plant_dt_s: float
    quantise: bool
    bus_bits: str
    code_version: str
    engine: str = "offline"  # offline | bus


@dataclass(frozen=True)
class Run:
    task: RunTask
    point: Point
    perturbation: int  # k of ψ(0) + k·perturbation_rad
    inputs: dict[str, Any]  # the full resolved inputs (what the key hashes)


# ----------------------------------------------------------------------------- loading
def _fail(where: str, message: str) -> SpecError:
    return SpecError(f"{where}: {message}" if where else message)


def _flatten_section(section: Any, where: str) -> dict[str, Any]:
    """``{"law.a_r": v}`` or ``{"law": {"a_r": v}}`` -> ``{"law.a_r": v}``, order kept."""
    if not isinstance(section, dict):
        raise _fail(where, f"must be a table, got {section!r}")
    flat: dict[str, Any] = {}
    for key, value in section.items():
        if key in KINDS and isinstance(value, dict) and "." not in key:
            for name, inner in value.items():
                flat[f"{key}.{name}"] = inner
        else:
            flat[key] = value
    return flat


def _check_name(full: str, controllers: tuple[str, ...], where: str) -> str:
    try:
        kind, name = split_name(full, default_kind="law")
        for controller in controllers:
            field_info(f"{kind}.{name}", controller)
    except ValueError as exc:
        raise _fail(where, str(exc)) from None
    return f"{kind}.{name}"


def _check_value(full: str, value: Any, controllers: tuple[str, ...], where: str) -> Any:
    if isinstance(value, Scale):
        for controller in controllers:
            default = field_info(full, controller).default
            if isinstance(default, bool) or not isinstance(default, (int, float)):
                raise _fail(where, f"{full} is not a number, it cannot be scaled")
        return value
    out = value
    try:
        for controller in controllers:
            out = coerce(field_info(full, controller), value, f"{where} {full}")
    except ValueError as exc:
        raise SpecError(str(exc)) from None
    return out


def _number_list(value: Any, n: int | None, where: str) -> list[float]:
    if not isinstance(value, list) or (n is not None and len(value) != n) or not all(
            isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
            for v in value):
        count = f"{n} numbers" if n is not None else "a list of numbers"
        raise _fail(where, f"expected {count}, got {value!r}")
    return [float(v) for v in value]


def _grid_values(full: str, raw: Any, controllers: tuple[str, ...], where: str) -> tuple:
    if isinstance(raw, dict):
        if len(raw) != 1 or next(iter(raw)) not in GRID_FORMS:
            raise _fail(where, f"a grid axis is a list or one of "
                        f"{{{', '.join(f'{f} = [...]' for f in GRID_FORMS)}}}, got {raw!r}")
        form, args = next(iter(raw.items()))
        if form == "scale":
            factors = _number_list(args, None, where)
            values: list[Any] = [Scale(f) for f in factors]
        else:
            start, stop, n = _number_list(args, 3, where)
            if not (n >= 1 and float(n).is_integer()):
                raise _fail(where, f"{form}: the number of values must be a whole number >= 1")
            if n > MAX_AXIS_VALUES:
                raise _fail(where, f"{form}: at most {MAX_AXIS_VALUES} values, got {n:g}")
            if form == "logspace":
                if start <= 0 or stop <= 0:
                    raise _fail(where, "logspace: start and stop must be > 0")
                values = np.geomspace(start, stop, int(n)).tolist()
            else:
                values = np.linspace(start, stop, int(n)).tolist()
    elif isinstance(raw, list):
        values = list(raw)
    else:
        raise _fail(where, f"a grid axis is a list of values, got {raw!r}")
    if not values:
        raise _fail(where, "empty grid axis (no values)")
    return tuple(_check_value(full, v, controllers, where) for v in values)


def _random_axis(full: str, raw: Any, controllers: tuple[str, ...], where: str) -> RandomAxis:
    if not isinstance(raw, dict) or len(raw) != 1 or next(iter(raw)) not in RANDOM_FORMS:
        raise _fail(where, f"a random parameter is one of "
                    f"{{{', '.join(f'{f} = [...]' for f in RANDOM_FORMS)}}}, got {raw!r}")
    form, args = next(iter(raw.items()))
    if form == "choice":
        if not isinstance(args, list) or not args:
            raise _fail(where, "choice: expected a non-empty list of values")
        return RandomAxis(full, form, tuple(_check_value(full, v, controllers, where)
                                            for v in args))
    lo, hi = _number_list(args, 2, where)
    if not lo < hi:
        raise _fail(where, f"{form}: expected [low, high] with low < high, got {args!r}")
    if not math.isfinite(hi - lo):
        raise _fail(where, f"{form}: the range [{lo!r}, {hi!r}] is wider than a float holds")
    if form == "loguniform" and lo <= 0:
        raise _fail(where, "loguniform: low must be > 0")
    probe = Scale(lo) if form == "scale_uniform" else lo
    _check_value(full, probe, controllers, where)  # a number field (int fields need choice)
    if form != "scale_uniform":
        for controller in controllers:
            base = field_info(full, controller).type_
            if base is int:
                raise _fail(where, f"{full} is an integer: use choice = [...]")
    return RandomAxis(full, form, (lo, hi))


def _typed(raw: dict, key: str, kind: type | tuple, default: Any, where: str = "") -> Any:
    if key not in raw:
        return default
    value = raw[key]
    ok = isinstance(value, kind) and not (isinstance(value, bool) and bool not in (
        kind if isinstance(kind, tuple) else (kind,)))
    if not ok:
        names = kind.__name__ if isinstance(kind, type) else " or ".join(k.__name__ for k in kind)
        raise _fail(where, f"{key} must be {names}, got {value!r}")
    return value


def parse_spec(raw: dict, source: str = "") -> SweepSpec:
    """A :class:`SweepSpec` from the parsed TOML (SpecError on any mistake)."""
    unknown = [k for k in raw if k not in TOP_KEYS]
    if unknown:
        raise SpecError(f"unknown key(s) {unknown}; a sweep file has {', '.join(TOP_KEYS)}")
    name = _typed(raw, "name", str, Path(source).stem if source else "sweep")
    scenarios = tuple(_typed(raw, "scenarios", list, []))
    controllers = tuple(_typed(raw, "controllers", list, []))
    if not scenarios:
        raise SpecError("scenarios: name at least one scenario (round, sudden, ... or FILE.csv)")
    if not controllers:
        raise SpecError(f"controllers: name at least one of {', '.join(known_controllers())}")
    for s in scenarios:
        if not isinstance(s, str):
            raise SpecError(f"scenarios: expected names, got {s!r}")
        try:
            get_scenario(s)
        except (ScenarioError, OSError) as exc:
            raise SpecError(f"scenarios: {exc}") from None
    for c in controllers:
        if c not in known_controllers():
            raise SpecError(f"controllers: unknown controller {c!r}; choose from "
                            f"{', '.join(known_controllers())}")
    engines = tuple(_typed(raw, "engines", list, ["offline"]))
    if not engines:
        raise SpecError(f"engines: name at least one of {', '.join(ENGINES)}")
    for e in engines:
        if e not in ENGINES:
            raise SpecError(f"engines: unknown engine {e!r}; choose from {', '.join(ENGINES)}")
    if len(set(engines)) != len(engines):
        raise SpecError(f"engines: each engine once, got {list(engines)}")
    perturbations = _typed(raw, "perturbations", int, 1)
    if not 1 <= perturbations <= MAX_PERTURBATIONS:
        raise SpecError(f"perturbations must be in 1..{MAX_PERTURBATIONS}, got {perturbations}")
    perturbation_rad = float(_typed(raw, "perturbation_rad", (int, float), 1e-9))
    if not (math.isfinite(perturbation_rad) and 0 <= perturbation_rad <= MAX_PERTURBATION_RAD):
        raise SpecError(f"perturbation_rad must be in [0, {MAX_PERTURBATION_RAD:g}] rad, got "
                        f"{perturbation_rad!r}")
    duration = _typed(raw, "duration_s", (int, float), None)
    if duration is not None and not (math.isfinite(duration)
                                     and METRICS_START_S < duration <= MAX_DURATION_S):
        raise SpecError(f"duration_s must be in ({METRICS_START_S:g}, {MAX_DURATION_S:g}] s "
                        f"(the indices of (72) start at {METRICS_START_S:g} s), got {duration!r}")
    plant_dt = float(_typed(raw, "plant_dt_s", (int, float), 0.001))
    steps = SAMPLE_PERIOD_S / plant_dt if math.isfinite(plant_dt) and plant_dt > 0 else 0.0
    if not (steps >= 1 and abs(steps - round(steps)) < 1e-9 * steps):
        raise SpecError(f"plant_dt_s must divide the {SAMPLE_PERIOD_S * 1e3:g} ms sample period "
                        f"(0.001, 0.002, 0.005, ...), got {plant_dt!r}")
    bus_bits = _typed(raw, "bus_bits", str, "exact")
    if bus_bits not in BUS_BITS_MODES:
        raise SpecError(f"bus_bits must be one of {', '.join(BUS_BITS_MODES)}, got {bus_bits!r}")

    seen: dict[str, str] = {}  # name -> section, to refuse a parameter set twice

    def claim(full: str, section: str) -> None:
        if full in seen and seen[full] != section:
            raise SpecError(f"{full} is set in both [{seen[full]}] and [{section}]")
        seen[full] = section

    fixed: dict[str, Any] = {}
    for key, value in _flatten_section(raw.get("fixed", {}), "[fixed]").items():
        full = _check_name(key, controllers, "[fixed]")
        claim(full, "fixed")
        if isinstance(value, dict) and set(value) == {"scale"}:
            value = Scale(_number_list([value["scale"]], 1, "[fixed]")[0])
        fixed[full] = _check_value(full, value, controllers, "[fixed]")

    cases: list[tuple[str, dict[str, Any]]] = []
    raw_cases = raw.get("cases", [])
    if not isinstance(raw_cases, list) or not all(isinstance(c, dict) for c in raw_cases):
        raise SpecError("cases must be an array of tables ([[cases]])")
    for i, case in enumerate(raw_cases):
        where = f"[[cases]] #{i + 1}"
        label = case.get("label", "")
        if not isinstance(label, str):
            raise _fail(where, f"label must be a string, got {label!r}")
        values = {}
        for key, value in _flatten_section({k: v for k, v in case.items() if k != "label"},
                                           where).items():
            full = _check_name(key, controllers, where)
            claim(full, "cases")
            if isinstance(value, dict) and set(value) == {"scale"}:
                value = Scale(_number_list([value["scale"]], 1, where)[0])
            values[full] = _check_value(full, value, controllers, where)
        cases.append((label or ", ".join(f"{k.split('.', 1)[1]}={_fmt(v)}"
                                         for k, v in values.items()) or "defaults", values))

    grid: dict[str, tuple] = {}
    for key, value in _flatten_section(raw.get("grid", {}), "[grid]").items():
        full = _check_name(key, controllers, "[grid]")
        claim(full, "grid")
        grid[full] = _grid_values(full, value, controllers, f"[grid] {full}")

    oneway: dict[str, tuple] = {}
    for key, value in _flatten_section(raw.get("oneway", {}), "[oneway]").items():
        full = _check_name(key, controllers, "[oneway]")
        claim(full, "oneway")
        oneway[full] = _grid_values(full, value, controllers, f"[oneway] {full}")

    random_raw = raw.get("random", {})
    if not isinstance(random_raw, dict):
        raise SpecError("[random] must be a table")
    samples = _typed(random_raw, "samples", int, 0, "[random]")
    seed = _typed(random_raw, "seed", int, 0, "[random]")
    include_nominal = _typed(random_raw, "include_nominal", bool, False, "[random]")
    axes = []
    for key, value in _flatten_section({k: v for k, v in random_raw.items()
                                        if k not in ("samples", "seed", "include_nominal")},
                                       "[random]").items():
        full = _check_name(key, controllers, "[random]")
        claim(full, "random")
        axes.append(_random_axis(full, value, controllers, f"[random] {full}"))
    if axes and samples < 1:
        raise SpecError("[random]: samples must be >= 1")
    if samples > MAX_RANDOM_SAMPLES:
        raise SpecError(f"[random]: samples must be at most {MAX_RANDOM_SAMPLES}, got {samples}")
    if samples and not axes:
        raise SpecError("[random]: samples given but no parameter to draw")
    if seed < 0:
        raise SpecError("[random]: seed must be >= 0")

    plots = raw.get("plots", {})
    if not isinstance(plots, dict) or any(k not in PLOT_KEYS for k in plots):
        raise SpecError(f"[plots] takes {', '.join(PLOT_KEYS)}, got {plots!r}")
    spec = SweepSpec(
        name=name, description=_typed(raw, "description", str, ""), scenarios=scenarios,
        controllers=controllers, engines=engines, perturbations=perturbations,
        perturbation_rad=perturbation_rad,
        perturb_link_seed=_typed(raw, "perturb_link_seed", bool, False),
        duration_s=None if duration is None else float(duration), plant_dt_s=plant_dt,
        quantise=_typed(raw, "quantise", bool, False), bus_bits=bus_bits, fixed=fixed,
        grid=grid, oneway=oneway, random_samples=samples if axes else 0, random_seed=seed,
        include_nominal=include_nominal and bool(axes), random_axes=tuple(axes),
        cases=tuple(cases), plots=dict(plots), source=source)
    _check_plots(spec)
    _check_engines(spec, seen)
    count = run_count(spec)
    if count > MAX_RUNS:
        raise SpecError(f"the sweep has {count:,} runs, at most {MAX_RUNS:,}: fewer values, "
                        "samples or perturbations")
    return spec


def run_count(spec: SweepSpec) -> int:
    """How many runs :func:`expand` makes of ``spec`` (without making them)."""
    grid = math.prod(len(values) for values in spec.grid.values())
    oneway = sum(len(values) for values in spec.oneway.values()) if spec.oneway else 1
    randoms = (spec.random_samples + int(spec.include_nominal)) if spec.random_axes else 1
    return (len(spec.scenarios) * len(spec.controllers) * len(spec.engines)
            * max(len(spec.cases), 1) * grid * oneway * randoms * spec.perturbations)


def _check_engines(spec: SweepSpec, names: dict[str, str]) -> None:
    """Every parameter the sweep sets reaches every engine it names."""
    for engine in spec.engines:
        for full, section in names.items():
            kind = full.split(".", 1)[0]
            if kind not in ENGINE_KINDS[engine]:
                raise SpecError(f"[{section}] {full}: the {engine} engine does not take "
                                f"{kind}.* parameters (it takes "
                                f"{', '.join(k + '.*' for k in ENGINE_KINDS[engine])})")


def _check_plots(spec: SweepSpec) -> None:
    swept = spec.swept
    for key in ("colour", "x"):
        if key in spec.plots:
            full = spec.plots[key]
            if not isinstance(full, str) or _normalise(full) not in swept:
                raise SpecError(f"[plots] {key}: {full!r} is not a swept parameter "
                                f"({', '.join(swept) or 'none'})")
            spec.plots[key] = _normalise(full)
    if "heatmap" in spec.plots:
        pair = spec.plots["heatmap"]
        if not (isinstance(pair, list) and len(pair) == 2
                and all(isinstance(p, str) and _normalise(p) in spec.grid for p in pair)):
            raise SpecError(f"[plots] heatmap: two [grid] parameters, got {pair!r}")
        spec.plots["heatmap"] = [_normalise(p) for p in pair]
    if "box" in spec.plots and not isinstance(spec.plots["box"], bool):
        raise SpecError(f"[plots] box: true or false, got {spec.plots['box']!r}")


def _normalise(full: str) -> str:
    try:
        kind, name = split_name(full, default_kind="law")
    except ValueError:
        return full
    return f"{kind}.{name}"


def load_spec(path: str | Path) -> SweepSpec:
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as exc:
        raise SpecError(f"cannot read {path}: {exc.strerror or exc}") from None
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise SpecError(f"{path}: not valid TOML: {exc}") from None
    try:
        return parse_spec(raw, source=str(path))
    except SpecError as exc:
        raise SpecError(f"{path.name}: {exc}") from None


# ----------------------------------------------------------------------------- overrides
def parse_cli_value(text: str) -> Any:
    """A command-line value: true/false, an int, a float, a duration with a
    unit (``2ms``) or a string."""
    from hil.simulation.link import parse_duration_s

    lowered = text.strip().lower()
    if lowered in ("true", "false"):
        return lowered == "true"
    for kind in (int, float):
        try:
            return kind(text)
        except ValueError:
            pass
    try:
        return parse_duration_s(text)
    except ValueError:
        return text.strip()


def with_overrides(spec: SweepSpec, fixed: Sequence[str] = (), grid: Sequence[str] = (),
                   perturbations: int | None = None, duration_s: float | None = None
                   ) -> SweepSpec:
    """The spec with ``NAME=VALUE`` fixed values and ``NAME=V1,V2,...`` grid
    axes from the command line (bare names are law parameters); a name given
    here replaces its axis or value in the file."""
    new_fixed, new_grid, new_oneway = dict(spec.fixed), dict(spec.grid), dict(spec.oneway)
    axes = list(spec.random_axes)
    controllers = spec.controllers

    def take(item: str, option: str) -> tuple[str, str]:
        name, sep, value = item.partition("=")
        if not sep or not name.strip():
            raise SpecError(f"{option} must be NAME=VALUE, got {item!r}")
        full = _check_name(name.strip(), controllers, option)
        if any(full in values for _, values in spec.cases):
            raise SpecError(f"{option} {full}: it is set by the [[cases]]; edit the file")
        new_fixed.pop(full, None)
        new_grid.pop(full, None)
        new_oneway.pop(full, None)
        axes[:] = [a for a in axes if a.name != full]
        _check_engines(spec, {full: option.lstrip("-")})
        return full, value

    for item in fixed:
        full, value = take(item, "--param")
        new_fixed[full] = _check_value(full, parse_cli_value(value), controllers, "--param")
    for item in grid:
        full, value = take(item, "--grid")
        values = [parse_cli_value(v) for v in value.split(",") if v.strip()]
        if not values:
            raise SpecError(f"--grid {full}: empty grid axis (no values)")
        new_grid[full] = tuple(_check_value(full, v, controllers, "--grid") for v in values)
    changes: dict[str, Any] = {"fixed": new_fixed, "grid": new_grid, "oneway": new_oneway,
                                   "random_axes": tuple(axes)}
    if not axes:
        changes.update(random_samples=0, include_nominal=False)
    if perturbations is not None:
        if perturbations < 1:
            raise SpecError(f"--perturbations must be >= 1, got {perturbations}")
        changes["perturbations"] = perturbations
    if duration_s is not None:
        if not (math.isfinite(duration_s) and duration_s > METRICS_START_S):
            raise SpecError(f"--duration must be > {METRICS_START_S:g} s (the indices of (72) "
                            f"start at {METRICS_START_S:g} s), got {duration_s}")
        changes["duration_s"] = float(duration_s)
    new = dataclasses.replace(spec, plots=dict(spec.plots), **changes)
    plots = new.plots
    for key in ("colour", "x"):
        if key in plots and plots[key] not in new.swept:
            del plots[key]
    if "heatmap" in plots and not all(p in new.grid for p in plots["heatmap"]):
        del plots["heatmap"]
    return new


# ----------------------------------------------------------------------------- expansion
def perturbation_offsets(n: int) -> list[int]:
    """k of ψ(0) + k·step for n runs: -3..3 for 7, 0 for 1, 0..1 for 2."""
    return list(range(-((n - 1) // 2), n // 2 + 1))


def _fmt(value: Any) -> str:
    if isinstance(value, Scale):
        return f"×{value.factor:g}"
    if isinstance(value, float):
        return f"{value:g}"
    return str(value)


def _resolve(full: str, value: Any, controller: str) -> Any:
    if isinstance(value, Scale):
        default = field_info(full, controller).default
        return float(default) * value.factor
    return value


def _random_points(spec: SweepSpec) -> list[tuple[str, dict[str, Any], bool]]:
    if not spec.random_axes:
        return [("", {}, False)]
    rng = np.random.default_rng(spec.random_seed)
    out: list[tuple[str, dict[str, Any], bool]] = []
    if spec.include_nominal:
        out.append(("nominal", {a.name: Scale(1.0) if a.form != "choice" else a.args[0]
                                for a in spec.random_axes}, True))
    for i in range(spec.random_samples):
        values: dict[str, Any] = {}
        for axis in spec.random_axes:
            lo_hi = axis.args
            if axis.form == "uniform":
                values[axis.name] = float(rng.uniform(*lo_hi))
            elif axis.form == "loguniform":
                values[axis.name] = float(math.exp(rng.uniform(math.log(lo_hi[0]),
                                                               math.log(lo_hi[1]))))
            elif axis.form == "scale_uniform":
                values[axis.name] = Scale(float(rng.uniform(*lo_hi)))
            else:  # choice
                values[axis.name] = axis.args[int(rng.integers(len(axis.args)))]
        out.append((f"sample {i + 1}", values, False))
    return out


def scenario_identity(name: str) -> str:
    """What the run key hashes for a scenario: its name, or a CSV's content."""
    if name in SCENARIOS:
        return name
    return "csv:" + hashlib.sha256(Path(name).read_bytes()).hexdigest()[:16]


def digest(obj: Any) -> str:
    text = json.dumps(obj, sort_keys=True, separators=(",", ":"), default=repr)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def oneway_points(spec: SweepSpec) -> list[tuple[str, dict[str, Any]]]:
    """(axis, values) of the one-way design: each axis through its values with
    the other axes at their first value (no one-way axes: one empty point)."""
    if not spec.oneway:
        return [("", {})]
    base = {name: values[0] for name, values in spec.oneway.items()}
    return [(name, {**base, name: value})
            for name, values in spec.oneway.items() for value in values]


def expand(spec: SweepSpec, code_version: str | dict[str, str]) -> list[Run]:
    """Every run of the sweep, in order: scenario, controller, engine, case,
    grid point, one-way point, random sample, perturbation. SpecError if a
    point cannot be built. ``code_version``: one for every engine, or one per
    engine."""
    versions = code_version if isinstance(code_version, dict) else \
        dict.fromkeys(spec.engines, code_version)
    cases = list(spec.cases) or [("", {})]
    grid_names = list(spec.grid)
    grid_points = [dict(zip(grid_names, combo))
                   for combo in itertools.product(*(spec.grid[n] for n in grid_names))]
    oneways = oneway_points(spec)
    randoms = _random_points(spec)
    offsets = perturbation_offsets(spec.perturbations)
    runs: list[Run] = []
    index = 0
    for scenario, controller, engine in itertools.product(
            spec.scenarios, spec.controllers, spec.engines):
        scenario_id = scenario_identity(scenario)
        version = versions[engine]
        # a bus run is always through the DBC's resolution: that is what it carries
        quantise = True if engine == "bus" else spec.quantise
        for (case_label, case_values), grid_values, (axis, oneway_values), \
                (r_label, r_values, nominal) in itertools.product(cases, grid_points,
                                                                  oneways, randoms):
            given = {**spec.fixed, **case_values, **grid_values, **oneway_values,
                     **r_values}
            values = {full: _resolve(full, v, controller) for full, v in given.items()}
            parts = [case_label] if case_label else []
            parts += [f"{n.split('.', 1)[1]}={_fmt(v)}" for n, v in grid_values.items()]
            if axis:
                parts.insert(0, f"{axis.split('.', 1)[1]}={_fmt(oneway_values[axis])}")
            if r_label:
                parts.append(r_label)
            label = ", ".join(parts) or "defaults"
            overrides: dict[str, dict[str, Any]] = {kind: {} for kind in KINDS}
            for full, value in values.items():
                kind, name = full.split(".", 1)
                overrides[kind][name] = value
            try:
                resolved = {kind: KINDS[kind].resolved(controller, overrides[kind])
                            for kind in KINDS if kind in ALWAYS_RESOLVED or (
                                kind in ENGINE_KINDS[engine])}
                if engine == "bus":  # the fault injection that stands for the link
                    from hil.sweep.bus import fault_spec

                    fault_spec(KINDS["link"].build(controller, overrides["link"]))
            except (ValueError, TypeError) as exc:
                raise SpecError(f"point {label!r} ({scenario}, {controller}, {engine}): "
                                f"{exc}") from None
            point = Point(index, scenario, controller, label, values, overrides, nominal,
                          engine, axis)
            index += 1
            for k in offsets:
                psi0 = k * spec.perturbation_rad
                run_overrides, run_resolved = overrides, resolved
                if spec.perturb_link_seed:  # another loss pattern for every perturbation
                    seed = resolved["link"]["seed"] + (k - offsets[0])
                    run_overrides = {**overrides, "link": {**overrides["link"], "seed": seed}}
                    run_resolved = {**resolved, "link": {**resolved["link"], "seed": seed}}
                inputs = {"scenario": scenario_id, "controller": controller,
                          "engine": engine, "resolved": run_resolved,
                          "psi0_offset_rad": psi0, "duration_s": spec.duration_s,
                          "plant_dt_s": spec.plant_dt_s, "quantise": quantise,
                          "bus_bits": spec.bus_bits, "code_version": version}
                task = RunTask(digest(inputs), scenario, controller, run_overrides, psi0,
                               spec.duration_s, spec.plant_dt_s, quantise,
                               spec.bus_bits, version, engine)
                runs.append(Run(task, point, k, inputs))
    return runs


def point_key(run: Run) -> str:
    """The same for every perturbation of one point."""
    inputs = {k: v for k, v in run.inputs.items() if k != "psi0_offset_rad"}
    inputs["resolved"] = dict(run.point.overrides.items())
    return digest([inputs, run.point.index, run.point.scenario, run.point.controller])
