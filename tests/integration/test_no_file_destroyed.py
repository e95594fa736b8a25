"""Outputs never destroy an input or an existing file (issue 20, item 5):
each case of the issue reproduced and refused in one line, before anything runs."""
from __future__ import annotations

import pytest

from hil.cli import main


@pytest.fixture(scope="module")
def run_folder(tmp_path_factory):
    out = tmp_path_factory.mktemp("run") / "r"
    assert main(["run", "--duration", "1", "--out", str(out), "--no-plots",
                 "--no-busload"]) == 0
    return out


def _snapshot(folder):
    return {p.name: p.read_bytes() for p in folder.iterdir() if p.is_file()}


def test_export_never_replaces_the_runs_bus_log(run_folder, capsys) -> None:
    before = _snapshot(run_folder)
    with pytest.raises(SystemExit) as info:  # refused when the options are parsed
        main(["export", str(run_folder), "--mcap", str(run_folder / "bus.log")])
    assert info.value.code == 2
    assert "must end in .mcap" in capsys.readouterr().err
    assert _snapshot(run_folder) == before


def test_export_replaces_an_existing_mcap_only_with_force(run_folder, tmp_path, capsys) -> None:
    pytest.importorskip("foxglove", reason="the viewers extra is not installed")
    target = tmp_path / "run.mcap"
    target.write_bytes(b"mine")
    assert main(["export", str(run_folder), "--mcap", str(target)]) == 2
    assert "exists" in capsys.readouterr().err and target.read_bytes() == b"mine"
    assert main(["export", str(run_folder), "--mcap", str(target), "--force"]) == 0
    assert target.read_bytes() != b"mine"


def test_run_mcap_is_checked_before_the_run(tmp_path, capsys) -> None:
    out = tmp_path / "r"
    with pytest.raises(SystemExit) as info:
        main(["run", "--duration", "1", "--out", str(out), "--mcap", "/proc/x.mcap"])
    assert info.value.code == 2 and "cannot" in capsys.readouterr().err
    assert not out.exists()  # nothing ran
    existing = tmp_path / "old.mcap"
    existing.write_bytes(b"mine")
    assert main(["run", "--duration", "1", "--out", str(out), "--mcap", str(existing)]) == 2
    assert "exists" in capsys.readouterr().err and not out.exists()


def test_compare_periodic_never_overwrites_an_existing_periodic_run(run_folder, tmp_path,
                                                                    capsys) -> None:
    out = tmp_path / "r"
    (out / "periodic").mkdir(parents=True)
    for path in run_folder.iterdir():
        if path.is_file():
            (out / "periodic" / path.name).write_bytes(path.read_bytes())
    before = _snapshot(out / "periodic")
    assert main(["run", "--duration", "1", "--out", str(out), "--compare-periodic",
                 "--no-plots"]) == 2
    assert "already holds a run" in capsys.readouterr().err
    assert _snapshot(out / "periodic") == before and not (out / "run.json").exists()


@pytest.mark.parametrize("command", ["sim", "sweep"])
def test_sim_and_sweep_refuse_a_hil_run_folder(run_folder, command, capsys) -> None:
    from hil.common.resources import preset_names, preset_path

    before = _snapshot(run_folder)
    argv = ["sim", "--duration", "1", "--no-plots", "--out", str(run_folder)] \
        if command == "sim" else \
        ["sweep", str(preset_path(preset_names()[0])), "--serial", "--no-plots",
         "--out", str(run_folder)]
    assert main(argv) == 2
    assert "holds a hil run folder" in capsys.readouterr().err
    assert _snapshot(run_folder) == before
