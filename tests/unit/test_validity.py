"""hil.common.validity: E2E receiver statuses, the window state machine, the timeout."""
from __future__ import annotations

import pytest
from hypothesis import given
from hypothesis import strategies as st

from hil.common.validity import (
    ERROR,
    IMPLAUSIBLE,
    INIT,
    INITIAL,
    INVALID,
    NODATA,
    NONEWDATA,
    OK,
    OKSOMELOST,
    REPEATED,
    VALID,
    WRONGSEQUENCE,
    MessageValidity,
    ValidityConfig,
    usable,
)


def _feed(v: MessageValidity, counters, t0: float = 0.0, dt: float = 0.01) -> list[str]:
    return [v.on_frame(t0 + i * dt, c) for i, c in enumerate(counters)]


def test_statuses_of_a_counter_sequence() -> None:
    v = MessageValidity("m", 0.01)
    assert v.state == NODATA
    assert _feed(v, [3, 4, 4, 6, 7, 12, 8, 9, 10, 11, 12, 13, 14, 15, 0, 1]) == [
        INITIAL, OK, REPEATED, OKSOMELOST, OK, WRONGSEQUENCE, OK, OK, OK, OK, OK, OK, OK, OK,
        OK, OK]
    assert v.lost_frames == 1  # 5 never arrived
    assert v.counts[WRONGSEQUENCE] == 1 and v.counts[REPEATED] == 1
    assert v.state == VALID and v.valid


def test_one_injected_frame_costs_no_genuine_frame() -> None:
    """The reference does not move on WRONGSEQUENCE (the old CounterMonitor made
    the injected counter the reference and rejected the next genuine frame)."""
    v = MessageValidity("m", None)
    _feed(v, [0, 1, 2])
    assert v.on_frame(0.1, 9) == WRONGSEQUENCE
    assert v.on_frame(0.2, 3) == OK


def test_a_restarted_sender_is_adopted_after_resync_frames() -> None:
    v = MessageValidity("m", None, ValidityConfig(resync_frames=2))
    _feed(v, [10, 11, 12])
    assert v.on_frame(1.0, 0) == WRONGSEQUENCE  # the restarted sender's counter 0 ...
    assert v.on_frame(1.1, 1) == INITIAL  # ... continued by 1: adopted
    assert v.on_frame(1.2, 2) == OK
    assert v.resyncs == 1
    # two unrelated wrong counters are no sequence
    assert v.on_frame(1.3, 9) == WRONGSEQUENCE
    assert v.on_frame(1.4, 5) == WRONGSEQUENCE
    assert v.on_frame(1.5, 3) == OK


def test_window_state_machine_invalid_and_back() -> None:
    cfg = ValidityConfig(window_size=10, max_error_valid=2, min_ok_invalid=5,
                         max_error_invalid=0)
    v = MessageValidity("m", None, cfg)
    v.on_frame(0.0, 0)
    assert v.state == VALID  # min_ok_init = 1
    for i in range(3):
        assert v.on_error(0.0, "crc") == ERROR
        assert v.state == (VALID if i < 2 else INVALID)
    counter = 0
    states = []
    for _ in range(10):
        counter += 1
        v.on_frame(0.0, counter)
        states.append(v.state)
    # window (10): OK E E E + k OK; the last error leaves it with the 10th OK
    # (max_error_invalid = 0), although 5 OK were in it after the 5th
    assert states == [INVALID] * 9 + [VALID]
    assert not MessageValidity("x", None).valid


def test_init_with_an_error_goes_invalid() -> None:
    v = MessageValidity("m", None)
    v.on_error(0.0, "crc")
    assert v.state == INVALID  # max_error_init = 0


def test_timeout_forgets_the_counter_and_reports_once() -> None:
    v = MessageValidity("hb", 0.1, ValidityConfig(timeout_periods=3))
    assert v.timeout_s == pytest.approx(0.3)
    v.on_frame(0.0, 7)
    assert v.poll(0.3) is None  # exactly at the timeout: not yet
    assert v.poll(0.3001) == NONEWDATA
    assert v.poll(0.5) is None  # once
    assert v.timed_out and not v.valid and v.state == NODATA
    assert v.on_frame(0.6, 0) == INITIAL  # a restarted sender is accepted
    assert v.valid and v.timeouts == 1


def test_implausible_content_moves_the_reference_but_is_not_usable() -> None:
    v = MessageValidity("sample", 0.01)
    v.on_frame(0.0, 0)
    assert v.on_frame(0.01, 1, plausible=False) == IMPLAUSIBLE
    assert v.reference_counter == 1
    assert v.classify(2) == OK
    assert v.last_usable_s == 0.0  # an implausible frame does not feed the timeout
    assert not usable(IMPLAUSIBLE) and usable(OKSOMELOST)


def test_reset_makes_the_next_frame_initial() -> None:
    v = MessageValidity("cmd", None)
    _feed(v, [4, 5])
    v.reset()
    assert v.on_frame(1.0, 0) == INITIAL


def test_bad_arguments() -> None:
    with pytest.raises(ValueError):
        ValidityConfig(max_delta_counter=0)
    with pytest.raises(ValueError):
        ValidityConfig(timeout_periods=0)
    with pytest.raises(ValueError):
        ValidityConfig(min_ok_invalid=11)
    with pytest.raises(ValueError):
        MessageValidity("m", None).on_frame(0.0, 16)


@given(st.lists(st.integers(0, 15), min_size=1, max_size=60))
def test_classify_predicts_on_frame(counters: list[int]) -> None:
    v = MessageValidity("m", None)
    for i, c in enumerate(counters):
        predicted = v.classify(c)
        assert v.on_frame(i * 0.01, c) == predicted
    assert sum(v.counts.values()) == len(counters)
    assert v.state in (INIT, VALID, INVALID)
