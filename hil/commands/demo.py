"""`hil demo`: start the stack (as `hil up`), fly the built-in mission through MAVSDK, write a report.

The built-in mission is hil/missions/square.plan: a 6 m square at 2 m depth (diving on the first leg),
0.5 m/s cruise, back to the start (24 m of track; the guidance flies rest-to-rest legs, so about 100 s).
It runs in real time by default: this is what a new user runs first and may watch in QGroundControl
(UDP 14550), and real time is what the vehicle will see in HIL with real hardware; `--lockstep` makes it
deterministic (and faster on an idle machine) instead. The whole demo takes about 2 minutes here.

Output: a summary on stdout and a run folder (default ./runs/demo-<timestamp>) with report.md, track.png
(top view and depth over time, from the simulator's truth log), truth.npz, summary.json and the
children's output (stack.log). Exit 0 only when MAVSDK reported the mission finished.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import numpy as np

from hil.analysis.track import TrackMetrics, track_metrics, waypoints_ned
from hil.commands.mission import mission_or_refuse, progress_printer, run_flight, start_stack, stop_stack
from hil.commands.up import add_stack_options, config_from_args, endpoints_text, parser
from hil.errors import UserError
from hil.missions.files import Mission, bundled_missions
from hil.run.signals import Stopped, stop_signals
from hil.run.supervisor import Supervisor
from vehicle_sim.records.truth_log import load_truth_log

DEMO_MISSION = "square"
ACCEPT_M = 0.5


def plot_track(path: Path, t: np.ndarray, pos: np.ndarray, wps: np.ndarray, title: str) -> None:
    """PNG: top view (east right, north up, m) with the planned path and waypoints; depth (m) vs time (s)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 4.8), gridspec_kw={"width_ratios": [1, 1.4]})
    a.plot(wps[:, 1], wps[:, 0], "--", color="0.5", label="planned path")
    a.plot(pos[:, 1], pos[:, 0], color="C0", label="truth track")
    for i, (n, e, _) in enumerate(wps):
        a.add_patch(plt.Circle((e, n), ACCEPT_M, fill=False, color="C3", lw=0.8))
        a.annotate(str(i + 1), (e, n), textcoords="offset points", xytext=(5, 5), color="C3")
    a.plot(pos[0, 1], pos[0, 0], "go", label="start")
    a.set_xlabel("east [m]")
    a.set_ylabel("north [m]")
    a.set_aspect("equal", adjustable="datalim")
    a.grid(True, alpha=0.3)
    a.legend(loc="best", fontsize=8)
    a.set_title("top view")
    b.plot(t, pos[:, 2], color="C0", label="truth depth")
    for d in np.unique(wps[:, 2]):
        b.axhline(d, color="0.6", ls=":", lw=0.8)
    b.invert_yaxis()
    b.set_xlabel("sim time [s]")
    b.set_ylabel("depth [m]")
    b.grid(True, alpha=0.3)
    b.set_title("depth")
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def write_report(run_dir: Path, mission: Mission, flight, metrics: TrackMetrics | None, cfg) -> Path:
    """report.md next to track.png; returns its path."""
    lines = [
        "# hil demo",
        "",
        f"- mission: `{mission.source}` ({len(mission)} waypoints)",
        f"- stack: vehicle `{cfg.vehicle}`, controller `{cfg.controller}`, personality `{cfg.personality}`, "
        f"{'lockstep' if cfg.lockstep else 'real time'}, CAN bus `{cfg.bus}`",
        f"- result: {'finished' if flight.finished else 'NOT finished'}; {flight.reached}/{flight.total} "
        f"waypoints (MAVSDK), {flight.duration_s:.1f} s wall",
    ]
    if flight.error:
        lines.append(f"- error: {flight.error}")
    if metrics is not None:
        lines += [
            f"- truth: {metrics.reached}/{len(metrics.closest_m)} waypoints within {ACCEPT_M} m, "
            f"max depth {metrics.max_depth_m:.2f} m",
            f"- tracking error (3-D distance to the planned path): RMS {metrics.rms_m:.3f} m, "
            f"max {metrics.max_m:.3f} m over {metrics.duration_s:.1f} s of sim time",
            "",
            "| waypoint | closest approach [m] |",
            "|---:|---:|",
            *(f"| {i + 1} | {c:.3f} |" for i, c in enumerate(metrics.closest_m)),
            "",
            "![track](track.png)",
        ]
    path = run_dir / "report.md"
    path.write_text("\n".join(lines) + "\n")
    return path


def _truth_metrics(truth: Path, mission: Mission, run_dir: Path) -> TrackMetrics | None:
    """The track against the mission from the simulator's truth log (and track.png); None without a log."""
    if not truth.exists():
        return None
    data = load_truth_log(truth)
    pos = data["eta"][:, :3]
    if not len(pos):
        return None
    wps = waypoints_ned(mission.waypoints)
    metrics = track_metrics(data["t"], pos, wps, ACCEPT_M)
    plot_track(run_dir / "track.png", data["t"], pos, wps, f"hil demo: {Path(mission.source).name}")
    return metrics


def _write_summary(path: Path, flight, metrics: TrackMetrics | None, total_s: float) -> None:
    """summary.json: what MAVSDK saw of the flight and, with a truth log, what the vehicle really did."""
    summary = {
        "finished": flight.finished,
        "waypoints": flight.total,
        "reached_mavsdk": flight.reached,
        "flight_s": round(flight.duration_s, 2),
        "total_s": round(total_s, 2),
        "error": flight.error,
    }
    if metrics is not None:
        summary |= {
            "reached_truth": metrics.reached,
            "max_depth_m": round(metrics.max_depth_m, 3),
            "tracking_rms_m": round(metrics.rms_m, 4),
            "tracking_max_m": round(metrics.max_m, 4),
            "closest_m": [round(c, 4) for c in metrics.closest_m],
        }
    path.write_text(json.dumps(summary, indent=2) + "\n")


def main(argv: list[str] | None = None) -> int:
    ap = parser("hil demo", "start the stack and fly the built-in mission through MAVSDK")
    ap.add_argument("--run-dir", default=None, help="run folder (default ./runs/demo-<timestamp>)")
    ap.add_argument(
        "--mission", default=DEMO_MISSION, help=f"bundled mission or file (default {DEMO_MISSION})"
    )
    ap.add_argument("--timeout", type=float, default=150.0, help="give up after S s of flight (150)")
    add_stack_options(ap)
    args = ap.parse_args(argv)
    mission = mission_or_refuse(args.mission)
    run_dir = Path(args.run_dir or f"runs/demo-{time.strftime('%Y%m%d-%H%M%S')}")
    try:
        run_dir.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise UserError(
            f"--run-dir {run_dir}: cannot create ({e.strerror}); pick a writable folder"
        ) from None
    args.truth_log = str(run_dir / "truth.npz")
    if args.params is None:
        args.params = str(run_dir / "params.json")  # a fresh parameter set: the demo ignores user tuning
    cfg = config_from_args(args)
    tty = sys.stdout.isatty()

    show = progress_printer(tty)
    print(f"hil demo: {mission.source} ({len(mission)} waypoints) -> {run_dir}\n{endpoints_text(cfg)}")
    t_start = time.monotonic()
    sup = poller = None
    flight = None
    with stop_signals():
        try:
            sup = Supervisor(cfg, max_restarts=args.max_restarts, out=lambda s: print(s, flush=True))
            poller = start_stack(sup)
            print(f"hil demo: stack up in {time.monotonic() - t_start:.1f} s; flying", flush=True)
            flight = run_flight(
                f"udpin://127.0.0.1:{args.api_port}",
                mission,
                speed_m_s=0.5,
                acceptance_m=ACCEPT_M,
                timeout_s=args.timeout,
                show=show,
            )
        except Stopped as s:
            print(f"\nhil demo: {s}: stopping", flush=True)
        finally:
            stop_stack(sup, poller)  # the simulator writes the truth log on SIGTERM
            if sup is not None:
                log = [f"### {c.name}\n{c.proc.output()}" for c in sup.children if c.proc is not None]
                (run_dir / "stack.log").write_text("\n\n".join(log) + "\n")
    if tty:
        print()
    if flight is None:
        return 130
    metrics = _truth_metrics(Path(cfg.truth_log), mission, run_dir)
    report = write_report(run_dir, mission, flight, metrics, cfg)
    _write_summary(run_dir / "summary.json", flight, metrics, time.monotonic() - t_start)
    print(
        f"hil demo: {'FINISHED' if flight.finished else 'NOT FINISHED'} "
        f"{flight.reached}/{flight.total} waypoints in {flight.duration_s:.0f} s"
        + (
            f"; truth: {metrics.reached}/{flight.total} within {ACCEPT_M} m, max depth "
            f"{metrics.max_depth_m:.2f} m, tracking error RMS {metrics.rms_m:.2f} m max {metrics.max_m:.2f} m"
            if metrics is not None
            else "; no truth log"
        ),
        flush=True,
    )
    if flight.error:
        print(f"hil demo: {flight.error}", file=sys.stderr)
    print(f"hil demo: report {report}", flush=True)
    return 0 if flight.finished else 1


__all__ = ["bundled_missions", "main", "plot_track", "write_report"]
