"""`hil scenario run` for every scenario kind: RUNNERS maps a scenario's kind (hil.scenarios.KINDS) to the
runner that flies it, writes its run folder and returns its summary line.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

from hil.analysis.metrics import compute_metrics, summary_line
from hil.analysis.report import write_run
from hil.errors import UserError
from hil.run import delivery
from hil.run.hil_path import run_hil
from hil.run.inprocess import run_inprocess
from hil.scenarios import model


def run_vehicle_scenario(sc: model.Scenario, path: str, out: Path, bus: str | None, progress: bool) -> str:
    """A vehicle scenario in process or over the HIL path (`path`), its run folder (hil.analysis.report) and
    its summary line with the speed reached. A process or link failure becomes one line (UserError)."""
    try:
        if path == "inprocess":
            result = run_inprocess(sc, progress=progress)
        else:
            result = run_hil(sc, out, bus=bus, progress=progress)
    except ValueError as e:
        raise UserError(str(e)) from None
    except (RuntimeError, TimeoutError, OSError) as e:  # a process or the link failed: one line
        first = str(e).splitlines()[0] if str(e) else type(e).__name__
        raise UserError(f"{path} run failed: {first} (process logs in {out})") from None
    write_run(result, sc, out, sc.text or None)
    m = compute_metrics(result.arrays, result.events, sc.metrics.settle_band, sc.metrics.after_s)
    return (
        f"hil scenario: {sc.name} [{result.path}] {summary_line(m)}; "
        f"{result.sim_s:.1f} sim s in {result.wall_s:.1f} wall s = {result.speed:.0f}x real time; "
        f"run folder {out}"
    )


# kind -> runner(scenario, path "inprocess" | "hil", run folder, CAN bus or None, progress) -> summary line
RUNNERS: dict[str, Callable[..., str]] = {
    "vehicle": run_vehicle_scenario,
    "multicopter-delivery": delivery.run_delivery_scenario,
}


def run_scenario(sc, path: str, out: Path, bus: str | None = None, progress: bool = True) -> str:
    """Run a loaded scenario (hil.scenarios.load) with its kind's runner; returns the summary line."""
    return RUNNERS[sc.kind](sc, path, out, bus, progress)
