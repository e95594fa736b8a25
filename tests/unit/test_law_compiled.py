"""The compiled law equals the Python law, sample for sample, exactly.

ET-ACC, ET-DAC and ET-ACC-smooth are one kernel each (controller_app/law/
et_acc.py, et_acc_smooth.py) that runs as Python source (the reference, and
what ``HIL_NO_JIT=1`` runs) or compiled by numba from that same source
(hil/common/jit.py). numba compiles without fast-math (no reassociation, no
FMA contraction) and calls the same libm for exp/tanh/atan2/cos/sin/pow, so
the two give the same IEEE doubles: the comparisons here are ``==``, on closed
loops (where a last-bit difference would grow, the trigger counts being
chaotic) and on random open-loop input sequences, errors included.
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

from controller_app.law import make_params
from controller_app.law.et_acc import EtAccController
from controller_app.law.et_acc_smooth import EtAccSmoothController
from controller_app.law.reference import get_scenario
from controller_app.law.types import Measurement, Reference
from hil.common import jit
from hil.simulation.link import LinkParams
from hil.simulation.simulator import simulate

ROOT = Path(__file__).resolve().parents[2]


def numba_expected() -> bool:
    try:
        import numba  # noqa: F401
    except ImportError:
        return False
    return not jit.jit_disabled()


needs_jit = pytest.mark.skipif(not numba_expected(), reason="numba missing or HIL_NO_JIT set")


def pair(name: str, **overrides):
    """(compiled, Python) controllers of the same law and parameters."""
    params = make_params(name, **overrides)
    cls = EtAccSmoothController if name == "et-acc-smooth" else EtAccController
    fast, reference = cls(params), cls(params, jit=False)
    assert fast.compiled and not reference.compiled
    return fast, reference


@needs_jit
def test_the_compiled_path_is_used_when_numba_is_there():
    for name in ("et-acc", "et-dac", "et-acc-smooth"):
        fast, _ = pair(name)
        assert type(fast._kernel).__name__ == "CPUDispatcher"


CLOSED_LOOPS = [
    ("round", "et-acc", {}), ("sudden", "et-acc", {}), ("round", "et-dac", {}),
    ("sudden", "et-dac", {}), ("round", "et-acc-smooth", {}),
    ("sudden", "et-acc-smooth", {"trigger_mode": "periodic"}),
    ("round", "et-acc", {"trigger_mode": "periodic", "steer_bias_reading": "lyapunov"}),
    ("round", "et-acc", {"steer_bias_reading": "scaled", "rate_filter_s": 0.05}),
    ("round", "et-acc", {"steer_bias_reading": "none", "lookahead_m": 0.3,
                         "heading_sat_rad": 1.0}),
    ("sudden-smooth", "et-acc", {"follow_distance_m": 0.5, "pursuit_origin_back_m": 1.0,
                                 "distance_sat_m": 2.0, "neurons": 7, "width_r": None}),
]


@needs_jit
@pytest.mark.parametrize("scenario, name, overrides", CLOSED_LOOPS)
def test_closed_loop_is_the_same_sample_for_sample(scenario, name, overrides):
    """30 s closed loops (the round's start, the sudden jump at 50 s is not
    reached: sudden-smooth's is at 50-54 s, so those run 60 s)."""
    duration = 60.0 if scenario.startswith("sudden") else 30.0
    fast, reference = pair(name, **overrides)
    link = LinkParams(delay_s=0.002, jitter_s=0.001, drop_rate=0.05, seed=7)
    a = simulate(fast, get_scenario(scenario), duration_s=duration, link=link)
    b = simulate(reference, get_scenario(scenario), duration_s=duration, link=link)
    assert a.t_s.size == b.t_s.size == round(duration / 0.01)
    for field in ("state", "traction_n", "steering_rad", "traction_sent", "steering_sent"):
        np.testing.assert_array_equal(getattr(a, field), getattr(b, field), err_msg=field)
    assert list(a.internals) == list(b.internals) == list(fast.INTERNAL_NAMES)
    for key in a.internals:
        np.testing.assert_array_equal(a.internals[key], b.internals[key], err_msg=key)
    assert a.traction_sent.sum() > 10 and a.steering_sent.sum() > 10  # the triggers were exercised


finite = st.floats(-60.0, 60.0, allow_nan=False)
samples = st.tuples(st.builds(Measurement, finite, finite, st.floats(-20.0, 20.0),
                              st.floats(-5.0, 30.0), st.floats(-3.0, 3.0), st.floats(-3.0, 3.0)),
                    st.builds(Reference, finite, finite, finite, finite, finite, finite),
                    st.sampled_from((0.01, 0.01, 0.01, 0.0, 0.5, -0.01)))  # the time step


@needs_jit
@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.sampled_from(("et-acc", "et-dac", "et-acc-smooth")),
       st.lists(samples, min_size=1, max_size=60),
       st.sampled_from(({}, {"trigger_mode": "periodic"}, {"rate_filter_s": 0.2},
                        {"steer_bias_reading": "scaled", "lookahead_m": 0.5})))
def test_any_input_sequence_gives_the_same_outputs_and_state(name, sequence, overrides):
    """Open loop on arbitrary finite inputs (target behind the car, time going
    backwards or standing still, gaps longer than MAX_STEP_S): every output,
    every internal and the whole state vector equal after every sample."""
    fast, reference = pair(name, **overrides)
    t = 0.0
    for measurement, ref, dt in sequence:
        t += dt
        assert fast.step(t, measurement, ref) == reference.step(t, measurement, ref)
        assert np.array(fast._s).tolist() == list(reference._s)


@needs_jit
@pytest.mark.parametrize("name", ["et-acc", "et-dac", "et-acc-smooth"])
def test_errors_are_the_same_and_leave_the_same_state(name):
    m = Measurement(1.0, 2.0, 0.6, 1.5, 0.05, 0.1)
    r = Reference(2.0, 3.0, 1.0, 0.5, 0.1, -0.05)
    fast, reference = pair(name)
    for law in (fast, reference):
        law.step(0.0, m, r)
    bad_inputs = [(math.nan, m, r), (0.01, m._replace(u_mps=math.inf), r),
                  (0.01, m, r._replace(ay_mps2=-math.inf))]
    for t, mm, rr in bad_inputs:
        errors = []
        for law in (fast, reference):
            with pytest.raises(ValueError, match="non-finite controller input") as info:
                law.step(t, mm, rr)
            errors.append(str(info.value))
        assert errors[0] == errors[1]
        assert np.array(fast._s).tolist() == list(reference._s)
    # a law value that overflows to inf (m = 1e308 × (1 + a_u) overflows in (35))
    fast, reference = pair(name, mass_kg=1e308)
    errors = []
    for law in (fast, reference):
        with pytest.raises(ValueError, match="non-finite continuous control law value") as info:
            law.step(0.0, m, r)
        errors.append(str(info.value))
    assert errors[0] == errors[1]
    assert np.array(fast._s).tolist() == list(reference._s)


@needs_jit
def test_a_division_by_zero_is_the_same_arithmetic_error():
    """a = 0 makes the gain of (64) divide by zero: ZeroDivisionError on both
    paths (numba's Python error model), which the offline loop reports as diverged."""
    m = Measurement(1.0, 2.0, 0.6, 1.5, 0.05, 0.1)
    r = Reference(2.0, 3.0, 1.0, 0.5, 0.1, -0.05)
    for law in pair("et-acc", cg_to_front_m=0.0):
        with pytest.raises(ZeroDivisionError):
            law.step(0.0, m, r)


def test_internals_only_when_asked():
    law = EtAccController(make_params("et-acc"))
    m = Measurement(1.0, 2.0, 0.6, 1.5, 0.05, 0.1)
    r = Reference(2.0, 3.0, 1.0, 0.5, 0.1, -0.05)
    quiet = EtAccController(make_params("et-acc"))
    quiet.record_internals = False
    full, bare = law.step(0.0, m, r), quiet.step(0.0, m, r)
    assert bare.internals == {} and len(full.internals) == len(law.INTERNAL_NAMES)
    assert bare._replace(internals={}) == full._replace(internals={})
    run = simulate(EtAccController(make_params("et-acc")), get_scenario("round"),
                   duration_s=6.0, record_internals=False)
    fresh = EtAccController(make_params("et-acc"))
    again = simulate(fresh, get_scenario("round"), duration_s=6.0)
    assert run.internals == {} and again.internals["sigma"].size == 600
    np.testing.assert_array_equal(run.steering_rad, again.steering_rad)
    assert fresh.record_internals  # simulate() restores the law's own switch
    # simulate() decides for its run, then gives the law its own switch back
    quiet_run = simulate(quiet, get_scenario("round"), duration_s=1.0)
    assert quiet_run.internals["sigma"].size == 100 and not quiet.record_internals


def _fresh_python(code: str, env: dict[str, str]) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True,
                          env={**os.environ, **env}, timeout=300)


def test_hil_no_jit_runs_the_python_law_and_never_imports_numba():
    code = ("import sys\n"
            "from controller_app.law import make_controller\n"
            "from controller_app.law.reference import get_scenario\n"
            "from hil.simulation.simulator import simulate\n"
            "c = make_controller('et-acc')\n"
            "r = simulate(c, get_scenario('round'), duration_s=6.0)\n"
            "print(c.compiled, 'numba' in sys.modules, r.steering_sent.sum())\n")
    done = _fresh_python(code, {"HIL_NO_JIT": "1"})
    assert done.returncode == 0, done.stderr
    compiled, numba_loaded, _ = done.stdout.split()
    assert (compiled, numba_loaded) == ("False", "False")


@needs_jit
def test_a_second_process_loads_the_cache_instead_of_compiling(tmp_path):
    """Each process start used to compile the plant's RK4 again (a closure's
    cache key held its compiled callee, pickled with a per-process id): the
    cache directory must not change on a second start."""
    code = ("from plant_emulator import model\n"
            "print(model.rk4_advance((0.0, 0.0, 0.7, 6.0, 0.1, 0.05), 900.0, 0.05, 1e-3, 10,"
            " model.VehicleParams()))\n")
    env = {"NUMBA_CACHE_DIR": str(tmp_path)}
    first = _fresh_python(code, env)
    assert first.returncode == 0, first.stderr
    files = {p: p.stat().st_mtime_ns for p in tmp_path.rglob("*") if p.is_file()}
    assert any(p.suffix == ".nbi" for p in files) and any(p.suffix == ".nbc" for p in files)
    second = _fresh_python(code, env)
    assert second.returncode == 0 and second.stdout == first.stdout
    assert {p: p.stat().st_mtime_ns for p in tmp_path.rglob("*") if p.is_file()} == files


def test_the_cache_digest_follows_every_file_the_kernel_depends_on(tmp_path, monkeypatch):
    """numba only checks the compiled function's own file; the cache directory
    is named by a digest of the packages of every kernel it calls."""
    outer, inner = tmp_path / "outer_pkg", tmp_path / "inner_pkg"
    for folder in (outer, inner):
        folder.mkdir()
        (folder / "__init__.py").write_text("")
    (inner / "helpers.py").write_text(
        "from hil.common.jit import kernel\n@kernel\ndef twice(x):\n    return 2.0 * x\n")
    (outer / "entry.py").write_text(
        "from hil.common.jit import kernel\nfrom inner_pkg.helpers import twice\n"
        "@kernel\ndef entry(x):\n    return twice(x) + 1.0\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    from outer_pkg.entry import entry

    before = jit.source_digest(entry)
    assert jit.source_digest(entry) == before
    (inner / "helpers.py").write_text(
        "from hil.common.jit import kernel\n@kernel\ndef twice(x):\n    return 2.0 * x  # edited\n")
    assert jit.source_digest(entry) != before
    variant = jit.specialise(entry, "variant", twice=jit.kernel(lambda x: x))
    assert jit.source_digest(variant) != jit.source_digest(entry)


def test_a_kernel_numba_cannot_compile_falls_back_with_one_warning(caplog):
    pytest.importorskip("numba")
    if jit.jit_disabled():
        pytest.skip("HIL_NO_JIT set")

    @jit.kernel
    def needs_objects(x):
        return x if object() else x  # noqa: RUF034 - a Python object: nopython mode refuses it

    with caplog.at_level("WARNING", logger="hil.common.jit"):
        assert jit.compiled(needs_objects, lambda numba: (numba.float64,)) is None
    assert "using the pure-Python path" in caplog.text
    assert needs_objects(2.0) == 2.0
    assert jit.compiled(needs_objects) is None  # asked again: no second attempt, no warning
    assert caplog.text.count("using the pure-Python path") == 1


def test_specialise_refuses_a_hook_the_kernel_does_not_call():
    @jit.kernel
    def base(x):
        return x

    with pytest.raises(ValueError, match="calls no 'nothing'"):
        jit.specialise(base, "bad", nothing=base)


def test_a_new_cache_directory_removes_the_older_ones_of_its_kernel(tmp_path):
    """One jit-<digest> directory per kernel and signature: compiling from
    edited sources removes the directory of the older sources, and only it."""
    def make(name: str, identity: str | None) -> Path:
        folder = tmp_path / name
        (folder / "sub").mkdir(parents=True)
        (folder / "sub" / "index.nbi").write_bytes(b"x")
        if identity is not None:
            (folder / jit.IDENTITY_FILE).write_text(identity)
        return folder

    old = make("jit-0000000000000001", "('pkg.entry', [], 'sig')")
    other_kernel = make("jit-0000000000000002", "('pkg.other', [], 'sig')")
    other_signature = make("jit-0000000000000003", "('pkg.entry', [], 'sig2')")
    unmarked = make("jit-0000000000000004", None)
    not_ours = make("numba-cache", "('pkg.entry', [], 'sig')")
    new = tmp_path / "jit-0000000000000005"
    removed = jit.prune_stale(new, "('pkg.entry', [], 'sig')")
    assert removed == [old] and not old.exists()
    assert all(p.is_dir() for p in (other_kernel, other_signature, unmarked, not_ours))
    assert (new / jit.IDENTITY_FILE).read_text() == "('pkg.entry', [], 'sig')"


def test_compiling_marks_its_cache_directory_with_the_kernel(tmp_path, monkeypatch):
    numba = pytest.importorskip("numba")
    if jit.jit_disabled():
        pytest.skip("HIL_NO_JIT is set")
    from numba.core import config

    monkeypatch.setattr(config, "CACHE_DIR", str(tmp_path))
    folder = tmp_path / "pkg_marked"
    folder.mkdir()
    (folder / "__init__.py").write_text("")
    (folder / "k.py").write_text(
        "from hil.common.jit import kernel\n@kernel\ndef halve(x):\n    return 0.5 * x\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    from pkg_marked.k import halve

    def sig(nb):
        return nb.float64(nb.float64)

    twin = jit.compiled(halve, sig)
    assert twin is not None and twin(3.0) == 1.5
    marked = [p for p in tmp_path.glob("jit-*") if (p / jit.IDENTITY_FILE).is_file()]
    assert [p.name for p in marked] == [f"jit-{jit.source_digest(halve, sig(numba))}"]
    assert (marked[0] / jit.IDENTITY_FILE).read_text() == jit.kernel_identity(halve, sig(numba))
