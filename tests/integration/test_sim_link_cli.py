"""``hil sim --delay/--jitter/--drop/--seed``: the command frames through the
link model (hil/simulation/link.py), counts in metrics.json, bad values rejected."""
from __future__ import annotations

import json

import numpy as np
import pytest

from hil.cli import main


def test_link_options_reach_the_simulator(tmp_path):
    out = tmp_path / "lossy"
    assert main(["sim", "--controller", "rdc", "--duration", "6", "--no-plots", "--out", str(out),
                 "--delay", "2ms", "--drop", "0.1", "--seed", "4"]) == 0
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["run"]["link"] == {"delay_s": 0.002, "jitter_s": 0.0, "drop_rate": 0.1,
                                      "seed": 4}
    link = metrics["link"]
    assert link["traction_frames_sent"] == link["steering_frames_sent"] == 600  # RDC: every sample
    # the documented streams: default_rng([seed, command]).random((n, 2))[:, 0] < rate
    for c, name in enumerate(("traction", "steering")):
        expected = int((np.random.default_rng([4, c]).random((600, 2))[:, 0] < 0.1).sum())
        assert link[f"{name}_frames_dropped"] == expected


def test_no_link_options_no_link_counts(tmp_path):
    out = tmp_path / "ideal"
    assert main(["sim", "--controller", "rdc", "--duration", "6", "--no-plots",
                 "--out", str(out)]) == 0
    metrics = json.loads((out / "metrics.json").read_text())
    assert "link" not in metrics and metrics["run"]["link"]["drop_rate"] == 0.0


def test_bad_drop_rate_is_a_one_line_error(tmp_path, capsys):
    with pytest.raises(SystemExit) as info:  # refused while parsing (cliargs.probability)
        main(["sim", "--duration", "1", "--no-plots", "--out", str(tmp_path), "--drop", "1.0"])
    assert info.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--drop: must be in [0, 1), got 1.0" in err[0]


@pytest.mark.parametrize("option", ["--delay=2min", "--jitter=-1ms", "--delay=fast"])
def test_bad_durations_are_usage_errors(tmp_path, capsys, option):
    with pytest.raises(SystemExit) as info:
        main(["sim", "--duration", "1", "--no-plots", "--out", str(tmp_path), option])
    assert info.value.code == 2
    assert "not a duration" in capsys.readouterr().err.strip().splitlines()[-1]
