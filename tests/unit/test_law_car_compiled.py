"""The compiled car-grade laws equal their Python run, sample for sample, exactly.

ET-ACC-car and Stanley are one kernel each (controller_app/law/et_acc_car.py,
stanley.py; the path-frame errors and the path point of pathframe.py are
kernels they call), and the reference governor's per-grid-point law of motion
is one (governor.py, ``governor_advance``): each runs as Python source (the
reference, what ``HIL_NO_JIT=1`` runs) or compiled by numba from that same
source (hil/common/jit.py). The comparisons are ``==`` (or ``repr`` equality,
which also tells −0.0 from 0.0 and keeps NaN): on closed loops on the plant
emulator and on the car chain (where a last-bit difference would grow: the
trigger decisions are chaotic in the last bit), on the governed reference
itself, and on random open-loop input sequences, errors included.
"""
from __future__ import annotations

import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from controller_app.law import et_acc_car, governor, make_params, stanley
from controller_app.law.envelope import ActuatorEnvelope
from controller_app.law.et_acc_car import CarLawConstants, EtAccCarController
from controller_app.law.governor import ReferenceGovernor
from controller_app.law.reference import Scenario, csv_scenario, get_scenario
from controller_app.law.stanley import StanleyConstants, StanleyController
from controller_app.law.types import Measurement, Reference
from hil.common import jit
from hil.simulation.link import LinkParams
from hil.simulation.simulator import simulate

ROOT = Path(__file__).resolve().parents[2]
LAWS = {"et-acc-car": EtAccCarController, "stanley": StanleyController}
FIELDS = ("state", "traction_n", "steering_rad", "traction_sent", "steering_sent")


def numba_expected() -> bool:
    try:
        import numba  # noqa: F401
    except ImportError:
        return False
    return not jit.jit_disabled()


needs_jit = pytest.mark.skipif(not numba_expected(), reason="numba missing or HIL_NO_JIT set")


def has_opendbc() -> bool:
    try:
        import opendbc  # noqa: F401
    except ImportError:
        return False
    return True


def knowledge(name: str, car: str | None) -> dict:
    """What the law is told of the car (the link's DBC envelope without one)."""
    if car is None:
        return {}
    from hil.vehicle.envelope import law_knowledge

    return law_knowledge(name, car)


CARS = [None, *(("TESLA_MODEL_3", "FORD_ESCAPE_MK4") if has_opendbc() else ())]


def pair(name: str, **overrides):
    """(compiled, Python) laws of the same name and parameters."""
    params = make_params(name, **overrides)
    fast, reference = LAWS[name](params), LAWS[name](params, jit=False)
    assert fast.compiled and not reference.compiled
    return fast, reference


def assert_same_run(a, b) -> None:
    for field in FIELDS:
        np.testing.assert_array_equal(getattr(a, field), getattr(b, field), err_msg=field)
    assert list(a.internals) == list(b.internals)
    for key in a.internals:
        np.testing.assert_array_equal(a.internals[key], b.internals[key], err_msg=key)


# ------------------------------------------------------------------ the layout
def test_the_parameter_vector_is_the_constants_in_order():
    """P_<FIELD> of et_acc_car is the position of CarLawConstants.<field>, and
    Stanley's own constants follow the base block: what the shells pack is
    what the kernels read."""
    for index, name in enumerate(CarLawConstants._fields):
        assert getattr(et_acc_car, f"P_{name.upper()}") == index, name
    assert et_acc_car.P_SIZE == len(CarLawConstants._fields)
    for index, name in enumerate(StanleyConstants._fields[1:]):
        assert getattr(stanley, f"P_{name.upper()}") == et_acc_car.P_SIZE + index, name
    law = StanleyController(make_params("stanley"), jit=False)
    assert law._p == [*law.constants.base, *law.constants[1:]]


@needs_jit
def test_the_compiled_paths_are_used_when_numba_is_there():
    s = get_scenario("round-smooth")
    for name in LAWS:
        fast, _ = pair(name)
        assert type(fast._kernel).__name__ == "CPUDispatcher"
        fast.prepare_reference(s.reference, 5.0, s.initial_state)
        assert fast.governor.compiled
        assert type(fast.governor._advance_kernel).__name__ == "CPUDispatcher"


# ------------------------------------------------------------ closed loops, plant emulator
CLOSED_LOOPS = [
    ("round", "et-acc-car", None, {}), ("round", "stanley", None, {}),
    ("sudden", "et-acc-car", None, {}), ("round-smooth", "stanley", None, {}),
    ("round", "et-acc-car", None, {"trigger_mode": "periodic"}),
    ("round", "et-acc-car", None, {"use_governor": False}),
    ("sudden-smooth", "stanley", None, {"use_governor": False, "yaw_damping_s": 0.05}),
    ("round-smooth", "et-acc-car", "TESLA_MODEL_3", {}),
    ("round-smooth", "stanley", "TESLA_MODEL_3", {}),
    ("round-r60", "et-acc-car", "FORD_ESCAPE_MK4", {}),
    # above 9 m/s: the Ford port's window around the measured curvature
    ("lane-change", "et-acc-car", "FORD_ESCAPE_MK4", {"accel_relative": 0.05}),
    ("lane-change", "stanley", "FORD_ESCAPE_MK4", {}),
]


@needs_jit
@pytest.mark.parametrize("scenario, name, car, overrides", CLOSED_LOOPS)
def test_closed_loop_on_the_plant_emulator_is_the_same_sample_for_sample(scenario, name, car,
                                                                         overrides):
    """The plant emulator's closed loop (a lossy delayed link, 30 s; the lane
    change's whole 46 s), states, commands, sent flags, every internal and
    the governed reference all equal."""
    if car is not None and not has_opendbc():
        pytest.skip("opendbc (the 'car' extra) is not installed")
    fast, reference = pair(name, **knowledge(name, car), **overrides)
    duration = 46.0 if scenario == "lane-change" else 30.0
    link = LinkParams(delay_s=0.002, jitter_s=0.001, drop_rate=0.05, seed=11)
    a = simulate(fast, get_scenario(scenario), duration_s=duration, link=link)
    b = simulate(reference, get_scenario(scenario), duration_s=duration, link=link)
    assert a.t_s.size == b.t_s.size == round(duration / 0.01) and a.diverged_at_s is None
    assert_same_run(a, b)
    assert fast.reference_rows() == reference.reference_rows()
    if name == "stanley" or overrides.get("trigger_mode") == "periodic":
        assert a.traction_sent.all() and a.steering_sent.all()
    else:  # the triggers were exercised, both ways
        assert 10 < a.traction_sent.sum() < a.t_s.size and 10 < a.steering_sent.sum() < a.t_s.size
    if car == "FORD_ESCAPE_MK4" and scenario == "lane-change":
        assert a.state[:, 3].max() > 9.5  # inside the curvature window's speeds


# ------------------------------------------------------------ the governed reference
def _csv_scenario(tmp_path: Path) -> Scenario:
    path = tmp_path / "hook.csv"
    path.write_text("x,y\n0,0\n12,0\n20,4\n24,12\n24,20\n16,26\n")
    return csv_scenario(path, waypoint_speed_mps=6.0)


@needs_jit
@pytest.mark.parametrize("case", ["round", "sudden", "round-smooth", "lane-change", "csv",
                                  "moving-start", "beyond-the-run", "never-on-it"])
def test_the_governor_is_the_same_compiled_and_in_python(case, tmp_path):
    """The governed reference (every row of its plan) and its look-ups; "never-on-it":
    the round at 1.26 m/s for a car capped at 1 m/s, 6,000 grid points behind
    the scenario and chasing it (every branch of the law of motion, the
    feed-forward's weight in each)."""
    scenario = _csv_scenario(tmp_path) if case == "csv" else get_scenario(
        {"moving-start": "round-r60", "beyond-the-run": "round",
         "never-on-it": "round-smooth"}.get(case, case))
    envelope = ActuatorEnvelope(jerk_up_max_mps3=4.9, jerk_down_max_mps3=4.9,
                                lat_accel_max_mps2=3.0, steer_rate_max_radps=0.4,
                                speed_max_mps=1.0 if case == "never-on-it" else 30.0)
    speed = 6.0 if case == "moving-start" else 0.0
    duration = scenario.duration_s if case == "never-on-it" else min(scenario.duration_s, 30.0)
    made = [ReferenceGovernor(scenario.reference, duration, envelope, speed,
                              scenario.initial_state[2], jit=jit_on) for jit_on in (True, False)]
    assert [g.compiled for g in made] == [True, False]
    fast, python = made
    until = duration + 12.0 if case == "beyond-the-run" else None  # past its horizon
    assert fast.rows(until) == python.rows(until)
    locked = [row[-1] for row in python.rows(until)]
    # the lane change is within these limits: the governed reference is the scenario
    assert all(locked) if case == "lane-change" else not all(locked)
    for t in (0.0, 0.004, 7.31, duration, 1e9):
        assert fast.point(t) == python.point(t) and fast.state_at(t) == python.state_at(t)


@pytest.mark.parametrize("jit_on", [True, False])
def test_a_copy_of_a_governed_law_runs_on_its_own(jit_on):
    """The controller node warms up on a deep copy of its law: the copy
    shares the governor's tables but extends its own plan, and stepping it
    changes nothing of the original."""
    import copy

    s = get_scenario("round")
    make = lambda: EtAccCarController(make_params("et-acc-car"), jit=jit_on)  # noqa: E731
    law, fresh = make(), make()
    for one in (law, fresh):
        one.prepare_reference(s.reference, 5.0, s.initial_state)
    twin = copy.deepcopy(law)
    assert twin.governor.path is law.governor.path  # shared, never written
    m = Measurement(*s.initial_state)
    for k in range(0, 1200, 7):  # the copy runs 12 s: its plan beyond the original's 5 s
        twin.step(k * 0.01, m, s.reference(k * 0.01))
    assert law.state == fresh.state and law.governor.rows() == fresh.governor.rows()
    assert law.governor.rows(12.0) == fresh.governor.rows(12.0) == twin.governor.rows(12.0)
    outs = [(one.step(0.0, m, s.reference(0.0)), one.state) for one in (law, fresh)]
    assert repr(outs[0]) == repr(outs[1])


# ------------------------------------------------------------ the car chain
@needs_jit
@pytest.mark.skipif(not has_opendbc(), reason="opendbc (the 'car' extra) is not installed")
@pytest.mark.parametrize("car, scenario, name", [
    ("TESLA_MODEL_3", "round-smooth", "et-acc-car"), ("FORD_ESCAPE_MK4", "round-r60", "stanley")])
def test_the_car_chain_is_the_same_with_the_python_law(car, scenario, name, tmp_path,
                                                       monkeypatch):
    """``hil run --car`` embedded (the car emulator, its port, the estimator,
    the gateway on the simulated clock), 8 s: with the laws and the governor
    on their Python path every file the run writes of the law, the car and the
    link is the same, byte for byte (floats written by repr)."""
    from hil.runner.chain import run_chain
    from hil.runner.options import RunOptions

    files = ("samples.csv", "triggers.csv", "truth.csv", "reference_retimed.csv",
             "reference_governor.csv")
    out = {}
    for path in ("compiled", "python"):
        if path == "python":  # the laws' own twins only: the car emulator stays as it is
            for module in (et_acc_car, governor):
                monkeypatch.setattr(module, "compiled", lambda *args, **kwargs: None)
        law = LAWS[name](make_params(name))
        assert law.compiled == (path == "compiled")
        run_dir = tmp_path / path
        run_chain(RunOptions(scenario=scenario, controller=name, run_dir=run_dir, car=car,
                             duration_s=8.0))
        out[path] = {f: (run_dir / f).read_bytes() for f in files}
    for f in files:
        assert out["compiled"][f] == out["python"][f], f
    assert out["compiled"]["samples.csv"].count(b"\n") == 801  # the header and 8 s of samples


# ------------------------------------------------------------ random input sequences
coord = st.floats(-60.0, 60.0, allow_nan=False)
measurements = st.builds(Measurement, coord, coord, st.floats(-20.0, 20.0),
                         st.floats(-5.0, 35.0), st.floats(-3.0, 3.0), st.floats(-3.0, 3.0))
references = st.builds(Reference, coord, coord, st.floats(-20.0, 20.0), st.floats(-20.0, 20.0),
                       st.floats(-20.0, 20.0), st.floats(-20.0, 20.0))
steps = st.sampled_from((0.01, 0.01, 0.01, 0.0, 0.5, -0.01, 0.013))  # the time step


@needs_jit
@settings(max_examples=50, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.sampled_from(tuple(LAWS)), st.sampled_from(CARS),
       st.sampled_from((None, "round", "round-smooth", "lane-change")),
       st.sampled_from(({}, {"trigger_mode": "periodic"}, {"envelope_margin": 0.5},
                        {"steer_relative": 0.1, "accel_relative": 0.1})),
       st.lists(st.tuples(measurements, references, steps), min_size=1, max_size=50))
def test_any_input_sequence_gives_the_same_outputs_and_state(name, car, governed, overrides,
                                                             sequence):
    """Open loop on arbitrary finite inputs (a car far off the path, rolling
    back, time going backwards, standing still or jumping past MAX_STEP_S),
    with or without a governed reference: every output, every internal and
    the whole state equal after every sample."""
    if name == "stanley":
        overrides = {k: v for k, v in overrides.items()
                     if k == "envelope_margin"}  # the periodic baseline has no triggers
    fast, reference = pair(name, **knowledge(name, car), **overrides)
    if governed is not None:
        s = get_scenario(governed)
        for law in (fast, reference):
            law.prepare_reference(s.reference, 20.0, s.initial_state)
    t = 0.0
    for measurement, ref, dt in sequence:
        t += dt
        a, b = fast.step(t, measurement, ref), reference.step(t, measurement, ref)
        assert repr(a) == repr(b)
        assert repr(fast.state) == repr(reference.state)


@needs_jit
@pytest.mark.parametrize("name", LAWS)
def test_errors_are_the_same_and_leave_the_same_state(name):
    m = Measurement(1.0, 2.0, 0.6, 1.5, 0.05, 0.1)
    r = Reference(2.0, 3.0, 1.0, 0.5, 0.1, -0.05)
    fast, reference = pair(name)
    for law in (fast, reference):
        law.step(0.0, m, r)
    bad = [(math.nan, m, r), (math.inf, m, r), (0.01, m._replace(u_mps=math.inf), r),
           (0.01, m, r._replace(ay_mps2=-math.inf)), (0.01, m._replace(x_m=math.nan), r)]
    s = get_scenario("round-smooth")
    governed = pair(name)
    for law in governed:
        law.prepare_reference(s.reference, 5.0, s.initial_state)
    for fast_law, python_law in ((fast, reference), governed):
        for t, mm, rr in bad:
            errors = []
            for law in (fast_law, python_law):
                with pytest.raises(ValueError, match="non-finite controller input") as info:
                    law.step(t, mm, rr)
                errors.append(str(info.value))
            assert errors[0] == errors[1]
            assert repr(fast_law.state) == repr(python_law.state)


@needs_jit
@pytest.mark.parametrize("name, overrides", [("stanley", {"softening_mps": 0.0}),
                                             ("et-acc-car", {"cross_length_m": 0.0})])
def test_a_division_by_zero_is_the_same_arithmetic_error(name, overrides):
    """A standing car with a zero softening speed (Stanley) or a zero approach
    length (ET-ACC-car) divides by zero: ZeroDivisionError on both paths
    (numba's Python error model), which the offline loop reports as diverged."""
    m = Measurement(0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    r = Reference(1.0, 0.5, 1.0, 0.0, 0.0, 0.0)
    for law in pair(name, **overrides):
        with pytest.raises(ZeroDivisionError):
            law.step(0.0, m, r)


# ------------------------------------------------------------ internals, HIL_NO_JIT, cache
@pytest.mark.parametrize("name", LAWS)
def test_internals_only_when_asked(name):
    s = get_scenario("round-smooth")
    quiet = LAWS[name](make_params(name))
    run = simulate(quiet, s, duration_s=5.0, record_internals=False)
    assert run.internals == {} and quiet.record_internals  # simulate() gives it back
    full = simulate(LAWS[name](make_params(name)), s, duration_s=5.0)
    assert full.internals["cross_track_m"].size == 500
    for field in FIELDS:
        np.testing.assert_array_equal(getattr(run, field), getattr(full, field))
    quiet.record_internals = False
    m = Measurement(*s.initial_state)
    assert quiet.step(0.0, m, s.reference(0.0)).internals == {}


def _fresh_python(code: str, env: dict[str, str]) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True,
                          env={**os.environ, **env}, timeout=300)


def test_hil_no_jit_runs_the_python_car_laws_and_never_imports_numba():
    code = ("import sys\n"
            "from controller_app.law import make_controller\n"
            "from controller_app.law.reference import get_scenario\n"
            "from hil.simulation.simulator import simulate\n"
            "for name in ('et-acc-car', 'stanley'):\n"
            "    c = make_controller(name)\n"
            "    r = simulate(c, get_scenario('round-smooth'), duration_s=3.0)\n"
            "    print(c.compiled, c.governor.compiled, r.steering_sent.sum() > 0)\n"
            "print('numba' in sys.modules)\n")
    done = _fresh_python(code, {"HIL_NO_JIT": "1"})
    assert done.returncode == 0, done.stderr
    assert done.stdout.split() == ["False", "False", "True"] * 2 + ["False"]


def test_the_cache_digest_covers_every_file_the_car_kernels_read():
    """numba checks only the compiled function's own file; the digest that
    names the cache directory covers the packages of every kernel reached:
    the path-frame errors (pathframe.py), the angle wrap (kinematics.py), the
    envelope kernels (et_acc_car.py) that Stanley and ET-ACC-car share, and
    the layout constants of the files they sit in."""
    law_dir = ROOT / "controller_app" / "law"
    for entry in (et_acc_car.car_law_kernel, stanley.stanley_kernel, governor.governor_advance):
        files = jit.source_files(entry)
        for callee in jit._closure(entry):
            assert Path(callee.__code__.co_filename).resolve() in files, callee.__qualname__
        for name in ("et_acc_car.py", "stanley.py", "pathframe.py", "kinematics.py",
                     "governor.py", "envelope.py"):
            assert law_dir / name in files, name
    reached = {f.__qualname__ for f in jit._closure(stanley.stanley_kernel)}
    assert {"path_errors_values", "wrap_angle", "steer_rate_at", "curvature_window",
            "held_step", "inputs_finite", "path_point_values"} <= reached


@settings(max_examples=200, deadline=None)
@given(st.lists(st.one_of(st.floats(-5.0, 5.0), st.just(math.nan)), min_size=1, max_size=30))
def test_the_governors_tables_fill_a_gap_with_the_last_value_before_it(values):
    """governor._fill (the heading and curvature where the scenario stands
    still): the last finite value before each gap, the first one before it
    starts, ``first`` where there is none at all."""
    out = governor._fill(np.array(values), 0.25)
    finite = [i for i, v in enumerate(values) if not math.isnan(v)]
    for i in range(len(values)):
        before = [j for j in finite if j <= i]
        want = values[before[-1]] if before else (values[finite[0]] if finite else 0.25)
        assert out[i] == want
