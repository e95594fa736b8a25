"""The tracebacks of issue 20, item 6: each is now one line and a clear exit
status (the sweep journal's cases: tests/unit/test_sweep_runner.py; the
bus-load timestamp glitch: tests/unit/test_busload_offline.py)."""
from __future__ import annotations

import shutil

import pytest

from hil.cli import main


@pytest.fixture(scope="module")
def blf_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("blf") / "r"
    assert main(["run", "--duration", "2", "--out", str(out), "--no-plots", "--no-busload",
                 "--log-format", "blf"]) == 0
    return out


def _export(folder, target, capsys) -> tuple[int, str]:
    pytest.importorskip("foxglove", reason="the viewers extra is not installed")
    code = main(["export", str(folder), "--mcap", str(target)])
    return code, capsys.readouterr().err


def test_export_of_a_damaged_blf_is_one_line(blf_run, tmp_path, capsys) -> None:
    folder = tmp_path / "damaged"
    shutil.copytree(blf_run, folder)
    data = bytearray((folder / "bus.blf").read_bytes())
    for i in range(400, min(len(data), 2000)):  # inside the first zlib container
        data[i] ^= 0x55
    (folder / "bus.blf").write_bytes(bytes(data))
    code, err = _export(folder, tmp_path / "x.mcap", capsys)
    assert code == 2 and "Traceback" not in err and "internal error" not in err
    assert "bus.blf" in err and "damaged BLF container" in err and err.count("\n") == 1
    assert not (tmp_path / "x.mcap").exists() and not (tmp_path / "x.mcap.partial").exists()


@pytest.mark.parametrize("content", ["[1,2,3]", "42", '"text"', "[" * 100_000])
def test_export_of_a_run_json_that_is_no_object_is_one_line(blf_run, tmp_path, capsys,
                                                            content) -> None:
    folder = tmp_path / "odd"
    shutil.copytree(blf_run, folder)
    (folder / "run.json").write_text(content)
    code, err = _export(folder, tmp_path / "x.mcap", capsys)
    assert code == 2 and "Traceback" not in err and "internal error" not in err
    assert "run.json" in err and err.count("\n") == 1
