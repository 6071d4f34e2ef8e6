"""Sweeps end to end on the local backends: the same rows in process, from 1 worker and from 2; the ledger
and its exports agree; a run that fails is a row with its error; a resume with another spec is refused."""

from __future__ import annotations

import json
import math
import sqlite3

import pyarrow.csv as pacsv
import pyarrow.parquet as pq
import pytest

from hil.sweeps.campaign import replay, run_sweep
from hil.sweeps.rows import deterministic
from hil.sweeps.spec import SpecError, load_spec

from .conftest import spec_text


def test_rows_do_not_depend_on_the_worker_count(write_spec, tmp_path):
    spec = load_spec(write_spec(spec_text(samples=3)))
    inline = run_sweep(spec, tmp_path / "w0", workers=0, progress=False, report=False)
    one = run_sweep(spec, tmp_path / "w1", workers=1, progress=False, report=False)
    two = run_sweep(spec, tmp_path / "w2", workers=2, progress=False)
    assert len(two) == spec.n_runs == 6
    assert (
        [deterministic(r) for r in one]
        == [deterministic(r) for r in two]
        == [deterministic(r) for r in inline]
    )
    # the runs ran in the pool's processes, not inline (which of the two takes how many is the scheduler's:
    # on a loaded machine one worker may take all six before the other has started)
    inline_workers = {r["worker"] for r in inline}
    workers = {r["worker"] for r in two}
    assert 1 <= len(workers) <= 2 and not workers & inline_workers, (workers, inline_workers)
    assert len({r["metrics"]["dof.z.max_abs"] for r in two}) == 6  # the axes change every run
    report = (tmp_path / "w2" / "report.md").read_text()
    assert "pass rate" in report and "![histograms.png](histograms.png)" in report
    for png in ("histograms", "vs_kick_n", "vs_scenario_controller_gains_PID_KP_Z"):
        assert (tmp_path / "w2" / f"{png}.png").stat().st_size > 1000


def test_ledger_and_exports_agree_and_a_failing_run_is_a_row(write_spec, tmp_path):
    # a 1e5 N kick sends the IMU beyond its full scale: the simulator raises, the run is an error row
    text = spec_text(samples=2) + (
        '[[axes]]\npath = "scenario.events[0].wrench_body[0]"\nvalues = [0.0, 1e5]\nname = "surge_kick_n"\n'
    )
    spec = load_spec(write_spec(text))
    out = tmp_path / "s"
    rows = run_sweep(spec, out, workers=2, progress=False)
    assert [r["run"] for r in rows] == list(range(8))
    bad = [r for r in rows if r["values"]["surge_kick_n"] == 1e5]
    assert len(bad) == 4 and all(r["status"] == "error" and "full scale" in r["message"] for r in bad)
    assert all(r["status"] in ("ok", "failed") for r in rows if r["values"]["surge_kick_n"] == 0.0)
    db = sqlite3.connect(out / "ledger.sqlite")
    ledger = [json.loads(x) for (x,) in db.execute("SELECT row FROM runs ORDER BY run")]
    assert ledger == rows
    for t in (pq.read_table(out / "rows.parquet"), pacsv.read_csv(out / "rows.csv")):
        d = t.to_pylist()
        assert [x["run"] for x in d] == list(range(8))
        for x, r in zip(d, rows):
            assert x["status"] == r["status"] and x["kick_n"] == r["values"]["kick_n"]
            for m, v in r["metrics"].items():
                if m in x:
                    assert (v is None and (x[m] is None or math.isnan(x[m]))) or x[m] == v
            assert x["replay"] == r["replay"] and f"--replay {r['run']}" in x["replay"]


def test_a_resume_with_another_spec_or_a_rerun_into_a_full_folder_is_refused(write_spec, tmp_path):
    spec = load_spec(write_spec(spec_text(samples=1)))
    run_sweep(spec, tmp_path / "s", workers=0, progress=False, report=False)
    with pytest.raises(SpecError, match="already holds 2 runs"):
        run_sweep(spec, tmp_path / "s", workers=0, progress=False)
    other = load_spec(write_spec(spec_text(samples=2), "other.toml"))
    with pytest.raises(SpecError, match="made by another spec"):
        run_sweep(other, tmp_path / "s", workers=0, progress=False, resume=True)


def test_a_rows_replay_command_flies_that_run_again_with_its_run_folder(write_spec, tmp_path):
    spec = load_spec(write_spec(spec_text(samples=1)))
    rows = run_sweep(spec, tmp_path / "s", workers=0, progress=False, report=False)
    k = 1
    assert f"--replay {k} " in rows[k]["replay"]
    summary = replay(spec, k, tmp_path / "replay")
    assert "run folder" in summary
    m = json.loads((tmp_path / "replay" / "metrics.json").read_text())
    assert m["position_rmse_m"] == rows[k]["metrics"]["position_rmse_m"]  # the same run, bit for bit
    assert m["dof"]["z"]["max_abs"] == rows[k]["metrics"]["dof.z.max_abs"]
    assert (tmp_path / "replay" / "report.md").exists() and (tmp_path / "replay" / "arrays.npz").exists()
