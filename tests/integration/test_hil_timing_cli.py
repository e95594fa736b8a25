"""``hil timing``: a short run prints every figure and exits by its verdict
(no timed assertion: the figures are this machine's, whatever they are)."""
from __future__ import annotations

import json
from pathlib import Path

import pytest

from hil.cli import main

FIGURES = ("state_send_error_ms", "longest_stall_ms", "stalls", "stall_causes", "overruns",
           "command_application", "controller_latency_ms", "controller_compute_latency_ms",
           "gc", "thread_counters", "histograms", "host", "targets", "qualifies")


def test_a_short_check_reports_every_figure_and_exits_by_its_verdict(tmp_path: Path,
                                                                     capsys) -> None:
    out = tmp_path / "timing"
    status = main(["timing", "--duration", "1.5", "--simulated-duration", "1",
                   "--out", str(out)])
    report = json.loads((out / "timing.json").read_text())
    assert set(FIGURES) <= set(report)
    for key in ("p50", "p99", "max", "count"):
        assert key in report["state_send_error_ms"]
        assert key in report["controller_latency_ms"]
    assert set(report["stalls"]) == {">2ms", ">10ms"}
    assert report["state_frames"]["expected"] == 150
    # the simulated clock's figure is exact whatever the host: every command at its stamp
    simulated = report["command_application"]["simulated"]
    assert simulated["count"] > 0 and simulated["exact"] == simulated["count"]
    assert simulated["max_ms"] == 0.0
    rows = {row["what"]: row["met"] for row in report["targets"]}
    assert len(rows) == 6 and rows["command application error, simulated clock"]
    assert report["qualifies"] == all(rows.values())
    assert status == (0 if report["qualifies"] else 1)
    printed = capsys.readouterr().out
    for text in ("state-frame send-time error: p50", "stalls:", "command application error",
                 "controller latency (bus timestamp -> sent)", "verdict: this machine"):
        assert text in printed
    assert printed.count("[met]") + printed.count("[NOT met]") == 6
    assert (out / "timing.png").stat().st_size > 10_000
    assert (out / "realtime" / "bus.log").exists()


def _host_reaches_out() -> bool:
    from hil.common.netns import private_network_check

    return private_network_check() is not None


# --duration, --rt-priority, --prepare-ms ... are refused while parsing: their
# cases are in test_cli_bad_values.py
@pytest.mark.parametrize("argv, message", [
    (["-i", "socketcan", "-c", "can0"], "test bus only"),
    pytest.param(["-i", "udp_multicast"], "runs inside a private network namespace only",
                 marks=pytest.mark.skipif(not _host_reaches_out(),
                                          reason="this host's network has only loopbacks")),
])
def test_bad_options_exit_2_with_one_line(argv, message, tmp_path: Path, capsys) -> None:
    assert main(["timing", *argv, "--out", str(tmp_path / "t")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].startswith("hil timing: ") and message in err[-1]
    assert not (tmp_path / "t" / "timing.json").exists()


def test_bad_cpu_list_is_refused_by_the_parser(capsys) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["timing", "--cpus", "one"])
    assert exc.value.code == 2
    assert "CPU list like 1 or 0,1 expected" in capsys.readouterr().err
