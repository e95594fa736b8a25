"""The sweep's execution pieces without a cluster: batch sizes, the Parquet
journal (whole parts, later over earlier, damaged parts skipped, the earlier
runs.jsonl read, compaction), SIGINT deferral."""
from __future__ import annotations

import json
import math
import os
import signal

import pytest

from hil.common.process import sigint_deferred
from hil.sweep.execute import (
    TARGET_TASK_S,
    Journal,
    batch_size,
    batches,
    estimated_run_s,
    run_batch,
)
from hil.sweep.runner import code_version, result_columns
from hil.sweep.spec import expand, parse_spec


def tasks(n: int, engine: str = "offline", duration_s: float | None = None) -> list:
    raw = {"name": "t", "scenarios": ["round"], "controllers": ["et-acc"], "perturbations": n,
           "engines": [engine]}
    if duration_s is not None:
        raw["duration_s"] = duration_s
    return [r.task for r in expand(parse_spec(raw), {engine: code_version(engine)})]


def test_batches_are_about_a_second_of_work_and_balance_the_workers():
    big = tasks(1000)
    size = batch_size(big, workers=2)
    assert 0.8 * TARGET_TASK_S <= size * estimated_run_s(big[0]) <= 1.2 * TARGET_TASK_S
    assert batch_size(tasks(40), workers=2) == 5  # at least 4 tasks per worker
    assert batch_size(tasks(3), workers=2) == 1
    assert batch_size(tasks(40, "bus"), workers=2) == 1  # a bus run is seconds of work
    # shorter runs: more of them per task
    assert batch_size(tasks(1000, duration_s=10.0), workers=2) > size
    groups = batches(big, size)
    assert [t for g in groups for t in g] == big and all(len(g) == size for g in groups[:-1])


def test_a_batch_is_its_runs_one_after_the_other_with_their_cpu_seconds():
    batch = tasks(2, duration_s=6.0)
    rows = run_batch(batch)
    assert [r["run_key"] for r in rows] == [t.key for t in batch]
    assert all(r["status"] == "ok" and r["cpu_s"] > 0.0 for r in rows)


def row(key: str, **values) -> dict:
    """A journal row as run_one writes it (every result column, finite indices)."""
    base = dict.fromkeys(result_columns())
    base.update(mte_le_m=0.06, mte_psi_rad=0.04)
    return {"run_key": key, "status": "ok", "error": "", "code_version": "src-test", **base,
            **values}


def test_journal_parts_round_trip_with_nulls_for_non_finite_floats(tmp_path):
    journal = Journal(tmp_path)
    assert journal.load() == {}
    journal.append([row("a", mte_le_m=0.0618, tst_t=159, diverged_at_s=None),
                    row("b", status="failed", mte_le_m=math.nan, tst_t=3,
                        fault_spec="tx:drop=0.1")])
    loaded = journal.load()
    assert loaded["a"] == row("a", mte_le_m=0.0618, tst_t=159, diverged_at_s=None,
                              fault_spec=None)
    assert loaded["b"]["mte_le_m"] is None and loaded["b"]["fault_spec"] == "tx:drop=0.1"
    assert isinstance(loaded["a"]["tst_t"], int) and journal.refused == {}
    assert not list(tmp_path.rglob(".*.tmp"))  # written to a hidden name, then renamed


def test_a_part_is_held_to_the_same_rules_as_a_runs_jsonl_line(tmp_path, caplog):
    """Journal.load validates every row, from a part as from the earlier JSONL
    (a part written by something else: NaN, no indices, text in a number)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    journal = Journal(tmp_path)
    journal.dir.mkdir()
    good = row("good")
    bad = [{**good, "run_key": "nan", "mte_le_m": math.nan},
           {**good, "run_key": "no-index", "mte_psi_rad": None},
           {**good, "run_key": "no-version", "code_version": None}]
    table = pa.Table.from_pylist([good, *bad])
    pq.write_table(table, journal.dir / "part-0-0-1.parquet")
    with caplog.at_level("WARNING", logger="hil.sweep.execute"):
        assert list(journal.load()) == ["good"]
    assert journal.refused == {"mte_le_m is not finite": 1, "no finite mte_psi_rad": 1,
                               "no code_version": 1}
    assert "row 2: mte_le_m is not finite: ignored, its run is done again" in caplog.text


def test_later_parts_win_compaction_keeps_every_run_damage_is_skipped(tmp_path, caplog):
    journal = Journal(tmp_path)
    journal.append([row("a", status="failed", error="diverged"), row("b")])
    journal.append([row("a")])  # --retry-failed
    journal.append([row("c", worker="w:1")])
    before = journal.load()
    assert before["a"]["status"] == "ok" and set(before) == {"a", "b", "c"}
    journal.compact()  # one part: a column a row lacked is null in it
    compacted = journal.load()
    assert len(journal.parts()) == 1 and set(compacted) == set(before)
    assert all({k: v for k, v in compacted[key].items() if v is not None}
               == {k: v for k, v in before[key].items() if v is not None} for key in before)
    damaged = journal.append([row("d")])
    damaged.write_bytes(damaged.read_bytes()[:30])
    (journal.dir / ".part-0.parquet.tmp").write_bytes(b"half")
    with caplog.at_level("WARNING", logger="hil.sweep.execute"):
        assert journal.load() == compacted  # d runs again
    assert journal.refused == {"unreadable journal part": 1}
    assert "unreadable journal part: ignored" in caplog.text


def test_the_runs_jsonl_of_an_earlier_version_is_read_under_the_parts(tmp_path, caplog):
    lines = [json.dumps(row("a", tst_t=1)), json.dumps(row("b", tst_t=2)), "not json",
             json.dumps(row("c"))[:20]]
    (tmp_path / "runs.jsonl").write_text("\n".join(lines))
    journal = Journal(tmp_path)
    journal.append([row("b", tst_t=20)])
    with caplog.at_level("WARNING", logger="hil.sweep.execute"):
        loaded = journal.load()
    assert loaded["a"]["tst_t"] == 1 and loaded["b"]["tst_t"] == 20 and "c" not in loaded
    assert journal.refused == {"not a JSON row": 2}
    assert caplog.text.count("not a JSON row: ignored") == 2


@pytest.fixture
def default_sigint():
    """Python's own SIGINT handler for the test (another test may have left its own)."""
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    yield
    signal.signal(signal.SIGINT, previous)


def test_a_sigint_inside_is_raised_on_the_way_out(default_sigint):
    done = []
    with pytest.raises(KeyboardInterrupt):
        with sigint_deferred():
            os.kill(os.getpid(), signal.SIGINT)
            for _ in range(1000):  # bytecodes run: Python would raise here without the deferral
                done.append(1)
            done.append("end of block")
    assert done[-1] == "end of block"
    with sigint_deferred():  # nothing arrived: nothing raised
        pass


def test_the_handler_in_place_gets_the_deferred_sigint_once():
    calls = []
    previous = signal.signal(signal.SIGINT, lambda signum, frame: calls.append(signum))
    try:
        with sigint_deferred():
            with sigint_deferred():  # nested: the inner one hands it to the outer one
                os.kill(os.getpid(), signal.SIGINT)
                os.kill(os.getpid(), signal.SIGINT)
            assert calls == []
        assert calls == [signal.SIGINT]
    finally:
        signal.signal(signal.SIGINT, previous)


def test_every_shipped_sweep_loads_and_the_remark2_grid_has_10000_runs():
    from pathlib import Path

    from hil.sweep import load_spec

    presets = sorted((Path(__file__).resolve().parents[2] / "hil/sweep/presets").glob("*.toml"))
    assert len(presets) >= 8
    for path in presets:
        spec = load_spec(path)
        runs = expand(spec, {engine: code_version(engine) for engine in spec.engines})
        assert runs, path
        if spec.name == "remark2-round-10k":
            assert len(runs) == len({r.task.key for r in runs}) == 10_000
            assert len({(r.point.values["law.a_r"], r.point.values["law.b_r"])
                        for r in runs}) == 625
