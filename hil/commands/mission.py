"""`hil mission FILE`: upload and fly a .plan / WPL mission through MAVSDK (native, mavsdk.asyncio).

Connects to a running stack (`--connect udpin://0.0.0.0:14540`, the API port of `hil up`) or starts one
(`--start`, supervised as by `hil up`). The file is parsed first: a malformed one is refused with one line
before anything starts. While flying, a progress line shows waypoint i of n and the distance (m) to the
next one. Ctrl-C / SIGTERM: MAVSDK action.hold() (the vehicle stays where it is) and exit 130.

`fly(url, mission, ...)` is the coroutine `hil demo` uses too; it returns a `FlightResult`.
"""

from __future__ import annotations

import asyncio
import math
import signal
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field

from common.geo import GeoOrigin
from hil.commands.up import (
    add_stack_options,
    config_from_args,
    endpoints_text,
    parser,
    start_supervised,
)
from hil.errors import UserError
from hil.missions.files import Mission, MissionFileError, load_mission, resolve_mission
from hil.run.signals import Stopped, stop_signals
from hil.run.supervisor import Supervisor


@dataclass
class FlightResult:
    """What a flight did: finished = MAVSDK reported the mission finished; reached = waypoints passed;
    duration_s = wall seconds from mission start to the end; interrupted = stopped by the user (held)."""

    total: int
    reached: int = 0
    finished: bool = False
    interrupted: bool = False
    duration_s: float = 0.0
    error: str | None = None
    max_depth_m: float = 0.0
    progress: list[tuple[float, int]] = field(default_factory=list)  # (wall s since start, current)


def distance_to(w, lat: float, lon: float, depth: float) -> float:
    """3-D distance (m) from (lat, lon, depth) to waypoint `w` (local tangent plane at w)."""
    n, e, _ = GeoOrigin(w.lat_deg, w.lon_deg, 0.0).to_ned(lat, lon, 0.0)
    return math.sqrt(n * n + e * e + (depth - w.depth_m) ** 2)


def progress_text(current: int, total: int, dist: float | None, depth: float | None, t: float) -> str:
    width = 20
    done = min(width, round(width * current / total)) if total else width
    bar = "#" * done + "." * (width - done)
    d = "   ?" if dist is None or not math.isfinite(dist) else f"{dist:5.1f}"
    z = "  ?" if depth is None else f"{depth:4.1f}"
    shown = min(current + 1, total)
    return f"[{bar}] waypoint {shown}/{total}  next {d} m  depth {z} m  {t:5.0f} s"


async def _first(gen, pred=lambda x: True, timeout: float = 15.0):
    async def inner():
        async for x in gen:
            if pred(x):
                return x

    return await asyncio.wait_for(inner(), timeout)


async def fly(
    url: str,
    mission: Mission,
    *,
    speed_m_s: float = 0.5,
    acceptance_m: float = 0.5,
    timeout_s: float | None = None,
    disarm: bool = True,
    show: Callable[[str], None] | None = None,
    stop: asyncio.Event | None = None,
) -> FlightResult:
    """Upload `mission`, arm, start, wait until finished (or timeout / `stop` set -> hold). `show` gets a
    progress line about twice a second. Errors end up in FlightResult.error (one line)."""
    # long: one MAVSDK session; its plugins, watcher tasks and shared state live exactly as long as it
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
    from mavsdk.asyncio.plugins.action import ActionAsync
    from mavsdk.asyncio.plugins.mission import MissionAsync
    from mavsdk.asyncio.plugins.telemetry import TelemetryAsync
    from mavsdk.plugins.mission import MissionPlan

    quiet_mavsdk()
    res = FlightResult(total=len(mission))
    if timeout_s is None:
        timeout_s = 120.0 + 3.0 * _path_length(mission) / speed_m_s
    stop = stop or asyncio.Event()
    cfg = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    async with Mavsdk(cfg) as m:
        await m.add_any_connection(url)
        system = await m.first_autopilot(timeout_s=20.0)
        if system is None:
            res.error = f"no autopilot heard on {url} in 20 s; is the stack up (`hil up`)?"
            return res
        tel, act, mis = TelemetryAsync(system), ActionAsync(system), MissionAsync(system)
        try:
            await _first(tel.subscribe_health(), lambda h: h.is_local_position_ok, 30)
        except TimeoutError:
            res.error = "the autopilot reports no position estimate after 30 s; check the simulator"
            return res
        await mis.upload_mission(MissionPlan(mission.to_mavsdk(speed_m_s, acceptance_m)))
        await act.arm()
        await mis.start_mission()
        t0 = time.monotonic()
        state = {"current": 0, "lat": None, "lon": None, "depth": None}

        async def watch_progress():
            async for p in mis.subscribe_mission_progress():
                if p.current != state["current"] or not res.progress:
                    res.progress.append((time.monotonic() - t0, p.current))
                state["current"] = p.current
                if p.total and p.current >= p.total:
                    return

        async def watch_position():
            async for pos in tel.subscribe_position():
                state["lat"], state["lon"] = pos.latitude_deg, pos.longitude_deg
                state["depth"] = -pos.relative_altitude_m
                res.max_depth_m = max(res.max_depth_m, state["depth"])

        pos_task = asyncio.ensure_future(watch_position())
        prog_task = asyncio.ensure_future(watch_progress())
        stop_task = asyncio.ensure_future(stop.wait())
        try:
            while True:
                done, _ = await asyncio.wait({prog_task, stop_task}, timeout=0.5)
                t = time.monotonic() - t0
                cur = state["current"]
                if show is not None:
                    dist = None
                    if state["lat"] is not None and cur < len(mission):
                        dist = distance_to(mission.waypoints[cur], state["lat"], state["lon"], state["depth"])
                    show(progress_text(cur, len(mission), dist, state["depth"], t), cur)
                if prog_task in done:
                    res.reached = len(mission)
                    res.finished = await mis.is_mission_finished()
                    break
                if stop_task in done or t > timeout_s:
                    res.reached = cur
                    res.interrupted = stop_task in done
                    if not res.interrupted:
                        res.error = f"mission not finished after {timeout_s:.0f} s (at waypoint {cur + 1})"
                    await act.hold()
                    disarm = False  # holding: the user decides what happens next
                    break
            res.duration_s = time.monotonic() - t0
            if disarm:
                await act.disarm()
        finally:
            for task in (pos_task, prog_task, stop_task):
                task.cancel()
    return res


def quiet_mavsdk(verbose: bool = False) -> None:
    """Route MAVSDK's own log: drop debug/info (unless verbose), print warnings and errors in one line."""
    from mavsdk.logging import LogLevel, log_subscribe

    def handler(level, message, file, line) -> bool:
        if verbose or level >= LogLevel.WARN:
            print(f"mavsdk: {level.name.lower()}: {message}", file=sys.stderr, flush=True)
        return True

    log_subscribe(handler)


def progress_printer(tty: bool, every_s: float = 5.0) -> Callable[..., None]:
    """A `show(line, step)` callback: redraws one line on a terminal; elsewhere (logs, CI) prints a line when
    the waypoint `step` changes and otherwise every `every_s` s (a lockstep mission may pass a waypoint in
    less than a second of wall time)."""
    last = [-math.inf, None]

    def show(line: str, step: int | None = None) -> None:
        if tty:
            print(f"\r\033[K{line}", end="", flush=True)
            return
        now = time.monotonic()
        if now - last[0] >= every_s or step != last[1]:
            last[0], last[1] = now, step
            print(line, flush=True)

    return show


def _path_length(mission: Mission) -> float:
    total = 0.0
    for a, b in zip(mission.waypoints, mission.waypoints[1:]):
        total += distance_to(a, b.lat_deg, b.lon_deg, b.depth_m)
    return total


def run_flight(url: str, mission: Mission, **kw) -> FlightResult:
    """`fly` in a fresh event loop; SIGINT / SIGTERM set its stop event (-> hold) instead of killing it."""

    async def main() -> FlightResult:
        stop = asyncio.Event()
        loop = asyncio.get_running_loop()
        for s in (signal.SIGINT, signal.SIGTERM):
            loop.add_signal_handler(s, stop.set)
        try:
            return await fly(url, mission, stop=stop, **kw)
        finally:
            for s in (signal.SIGINT, signal.SIGTERM):
                loop.remove_signal_handler(s)

    return asyncio.run(main())


class _Poller:
    """Polls a Supervisor from a thread while the flight runs in the main thread."""

    def __init__(self, sup) -> None:
        self.sup = sup
        self._stop = threading.Event()
        self._t = threading.Thread(target=self._run, name="supervisor", daemon=True)
        self._t.start()

    def _run(self) -> None:
        while not self._stop.wait(0.2):
            self.sup.poll()

    def close(self) -> None:
        self._stop.set()
        self._t.join(2.0)


def mission_or_refuse(name_or_path: str) -> Mission:
    """A bundled mission name or a mission file -> Mission; a bad one raises hil.errors.UserError
    ("refused: ...")."""

    try:
        return load_mission(resolve_mission(name_or_path))
    except MissionFileError as e:
        raise UserError(f"refused: {e}") from None


def start_stack(sup) -> _Poller:
    """Start a hil.run.supervisor.Supervisor (hil.commands.up.start_supervised; hil.run.signals.Stopped on a
    stop signal), then poll it from a thread; stop both with stop_stack."""

    start_supervised(sup)
    return _Poller(sup)


def stop_stack(sup, poller: _Poller | None) -> None:
    """Stop the poller thread, then the supervised stack (either may be None: not started)."""
    if poller is not None:
        poller.close()
    if sup is not None:
        sup.stop()


def main(argv: list[str] | None = None) -> int:
    ap = parser("hil mission", "upload and fly a QGroundControl .plan or WPL mission through MAVSDK")
    ap.add_argument("file", help="mission file (.plan or QGC WPL 110), or a bundled name: square, lawnmower")
    ap.add_argument("--connect", default="udpin://0.0.0.0:14540", help="MAVSDK connection URL of the stack")
    ap.add_argument("--start", action="store_true", help="start a supervised stack first (like `hil up`)")
    ap.add_argument("--speed", type=float, default=0.5, help="default speed m/s for waypoints without one")
    ap.add_argument("--accept", type=float, default=0.5, help="default acceptance radius m")
    ap.add_argument("--timeout", type=float, default=None, help="give up (and hold) after S s")
    ap.add_argument("--stay-armed", action="store_true", help="do not disarm when the mission finished")
    add_stack_options(ap)
    args = ap.parse_args(argv)
    if not (args.speed > 0 and args.accept > 0):
        raise UserError("--speed and --accept must be > 0")
    mission = mission_or_refuse(args.file)
    print(f"hil mission: {mission.source}: {len(mission)} waypoints ({mission.kind})", flush=True)
    sup = poller = None
    url = args.connect
    tty = sys.stdout.isatty()
    stack_guard = stop_signals()  # SIGTERM while the stack starts: stop it, leave nothing behind

    show = progress_printer(tty)
    try:
        stack_guard.__enter__()
        if args.start:
            cfg = config_from_args(args)
            print(endpoints_text(cfg), flush=True)
            sup = Supervisor(cfg, max_restarts=args.max_restarts, out=lambda s: print(s, flush=True))
            poller = start_stack(sup)
            url = f"udpin://127.0.0.1:{args.api_port}"
        res = run_flight(
            url,
            mission,
            speed_m_s=args.speed,
            acceptance_m=args.accept,
            timeout_s=args.timeout,
            disarm=not args.stay_armed,
            show=show,
        )
    except Stopped as s:
        print(f"hil mission: {s}: stopped before the mission started", flush=True)
        return 130
    finally:
        stop_stack(sup, poller)
        stack_guard.__exit__(None, None, None)
    if tty:
        print()
    if res.interrupted:
        print(f"hil mission: interrupted at waypoint {res.reached + 1}/{res.total}: holding", flush=True)
        return 130
    if res.error:
        print(f"hil mission: {res.error}", file=sys.stderr, flush=True)
        return 1
    print(
        f"hil mission: finished {res.reached}/{res.total} waypoints in {res.duration_s:.0f} s, "
        f"max depth {res.max_depth_m:.2f} m",
        flush=True,
    )
    return 0 if res.finished else 1
