"""`python -m hil.run.scenario_sim SCENARIO --hil tcp:PORT --bus mcast:N --record FILE.npz`: the simulator
process of a HIL scenario run.

vehicle_sim's lockstep loop (HIL server + DroneCAN ESC bank) around the scenario's ScenarioSimCore
(hil.run.sim_side: warm-up hold, events, seeded sensors). At the start tick it prints ``WAITING start`` and
holds the lockstep clock until it receives SIGUSR1 (the runner has armed the autopilot and started the
mission over MAVLink by then), prints ``STARTED`` and runs ``duration_s`` more. It records, at every
control tick after the start, the truth (eta NED m / ZYX rad, nu body FRD), the applied thruster commands
and forces (N), and at the end writes them with the fired events to the --record file, then prints
``DONE``. SIGTERM / SIGINT stop it (the record is still written). Lines: READY when listening.
"""

from __future__ import annotations

import argparse
import inspect
import signal
import sys
import threading

import numpy as np

from bridge.mavlink.endpoint import parse_endpoint
from hil.run.sim_side import build_sim_core
from hil.scenarios.model import ScenarioError, load_scenario
from vehicle_sim.faces.esc_nodes import EscBank
from vehicle_sim.faces.px4_hil import HilServer
from vehicle_sim.simulator import SimulatorLoop


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="hil-scenario-sim")
    ap.add_argument("scenario")
    ap.add_argument("--hil", required=True, help="tcp:PORT")
    ap.add_argument("--bus", required=True, help="mcast:N, socketcan:IFACE or virtual:NAME")
    ap.add_argument("--record", required=True, help="output .npz")
    ap.add_argument("--status-every", type=float, default=1.0, help="status line period, sim s")
    ap.add_argument("--start-timeout", type=float, default=60.0, help="wall s to wait for SIGUSR1")
    ap.add_argument(
        "--lockstep-every",
        type=int,
        default=0,
        help="wait for the autopilot every N IMU ticks (0: every control tick, 1: every tick)",
    )
    return ap


def _save_record(path: str, rows: dict[str, list], core) -> None:
    """The run's record for hil.run.hil_path: the control-rate rows, the events fired, the start (sim s)."""
    np.savez(
        path,
        **{k: np.array(v, dtype=float) for k, v in rows.items()},
        event_t=np.array([t for t, _ in core.fired], dtype=float),
        event_name=np.array([n for _, n in core.fired], dtype=str),
        start_s=np.array(core.start_us * 1e-6),
    )


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    try:
        sc = load_scenario(args.scenario)
    except ScenarioError as e:
        print(f"hil-scenario-sim: {e}", file=sys.stderr, flush=True)
        return 2
    core = build_sim_core(sc, 1.0 / sc.loop_rate_hz)
    ctrl_every = max(1, round((1.0 / sc.loop_rate_hz) / core.period_s))
    go = threading.Event()
    stop = threading.Event()
    rows: dict[str, list] = {"t": [], "eta": [], "nu": [], "commands": [], "forces": []}

    def gate() -> None:
        flush = getattr(hil, "flush", None)  # lockstep_every > 1 holds unwaited ticks: send them now, so
        if callable(flush):  # the estimate the autopilot reports while we hold is that of the last tick
            flush()
        print(f"hil-scenario-sim: WAITING start t={core.t_s:.3f}", flush=True)
        if not go.wait(args.start_timeout) and not stop.is_set():
            print("hil-scenario-sim: no start signal; starting anyway", flush=True)
        print("hil-scenario-sim: STARTED", flush=True)

    core.gate = gate
    base_advance = core.advance

    def advance() -> None:
        k = (core.t_us - core.start_us) // core.period_us
        if core.t_us >= core.start_us and k % ctrl_every == 0:
            p = core.plant
            rows["t"].append(core.t_rel_s)
            rows["eta"].append(p.eta())
            rows["nu"].append(p.nu())
            rows["commands"].append(core.commands.copy())
            rows["forces"].append(p.thruster_forces())
        base_advance()

    core.advance = advance
    core.plain_tick = False  # the tick records: not the one compiled call
    vehicle = core.plant.vehicle
    endpoint = parse_endpoint(args.hil, "127.0.0.1")
    hil = HilServer(endpoint, core.n, core.sensors.config.pressure)
    esc = EscBank(args.bus, [(t.esc_index, t.node_id, t.name) for t in vehicle.thrusters])
    extra = {}
    if args.lockstep_every != 1 and "lockstep_every" in inspect.signature(SimulatorLoop).parameters:
        # wait only on control ticks: the start tick is one (hil.run.sim_side), so the run stays deterministic
        extra["lockstep_every"] = ctrl_every if args.lockstep_every == 0 else args.lockstep_every
    loop = SimulatorLoop(
        core,
        hil=hil,
        esc=esc,
        lockstep=True,
        free_run="off",  # the client is our autopilot: its first answer is waited for however long it takes
        status_every_s=args.status_every,
        out=lambda s: print(s, flush=True),
        f_max_n=np.array([t.max_forward_n for t in vehicle.thrusters], dtype=float),
        **extra,
    )

    def on_term(signum, frame) -> None:
        stop.set()
        go.set()
        loop.stop()

    signal.signal(signal.SIGTERM, on_term)
    signal.signal(signal.SIGINT, on_term)
    signal.signal(signal.SIGUSR1, lambda s, f: go.set())
    host, port = hil.address
    print(f"hil-scenario-sim: {sc.name} READY hil=tcp:{host}:{port} bus={args.bus}", flush=True)
    try:
        loop.run(core.start_us * 1e-6 + sc.duration_s)
    finally:
        hil.close()
        esc.close()
        _save_record(args.record, rows, core)
        print(f"hil-scenario-sim: DONE t={core.t_rel_s:.3f}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
