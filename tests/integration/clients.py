"""Client helpers the integration tests share: MAVSDK (asyncio) and MAVProxy as a child process.

Loopback only: every client connects to 127.0.0.1 on ports the tests got from the conftest fixtures.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import os
import re
import subprocess
import sys
import threading
import time
from collections.abc import AsyncIterator, Callable
from pathlib import Path

from autopilot.gcs.personality import get_personality
from hil.run.stack import Stack, StackConfig


def first_helper(default_timeout_s: float) -> Callable:
    """An async `first(gen, pred=always, timeout=default_timeout_s)`: the first item of the async iterator
    `gen` for which pred(item) holds; asyncio.TimeoutError after `timeout` s."""

    async def first(gen, pred=lambda x: True, timeout: float = default_timeout_s):
        async def inner():
            async for x in gen:
                if pred(x):
                    return x

        return await asyncio.wait_for(inner(), timeout)

    return first


@contextlib.asynccontextmanager
async def mavsdk_autopilot(port: int, timeout_s: float) -> AsyncIterator:
    """A MAVSDK (native, asyncio) ground station listening on udpin://127.0.0.1:port; yields the first
    autopilot it sees within timeout_s (None if none)."""
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk

    cfg = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    async with Mavsdk(cfg) as m:
        await m.add_any_connection(f"udpin://127.0.0.1:{port}")
        yield await m.first_autopilot(timeout_s=timeout_s)


@contextlib.asynccontextmanager
async def grpc_drone(port: int, grpc_port: int, connect_timeout_s: float) -> AsyncIterator:
    """A mavsdk_grpc System (its mavsdk_server on grpc_port) listening on udpin://127.0.0.1:port; yields it
    once connected (asyncio.TimeoutError after connect_timeout_s) and stops its server on the way out."""
    from mavsdk_grpc import System

    drone = System(port=grpc_port)
    try:
        await drone.connect(system_address=f"udpin://127.0.0.1:{port}")
        await first_helper(connect_timeout_s)(drone.core.connection_state(), lambda s: s.is_connected)
        yield drone
    finally:
        drone._stop_mavsdk_server()


def grpc_mission_items(waypoints, speed_m_s: float, is_fly_through: bool, acceptance_radius_m: float) -> list:
    """mavsdk_grpc MissionItems for (lat, lon, relative alt) waypoints, everything else unset (NaN, NONE)."""
    from mavsdk_grpc.mission import MissionItem

    nan = math.nan
    return [
        MissionItem(
            lat,
            lon,
            alt,
            speed_m_s,
            is_fly_through,
            nan,
            nan,
            MissionItem.CameraAction.NONE,
            nan,
            nan,
            acceptance_radius_m,
            nan,
            nan,
            MissionItem.VehicleAction.NONE,
        )
        for lat, lon, alt in waypoints
    ]


def bare_app(hil_port: int, gcs_port: int, tmp_path: Path):
    """The real AutopilotApp with no simulator behind it: HIL client to tcp:127.0.0.1:hil_port, no CAN bus,
    its GCS face on udpin:127.0.0.1:gcs_port, parameters in tmp_path."""
    from autopilot.app import AppConfig, AutopilotApp

    return AutopilotApp(
        AppConfig(
            hil=f"tcp:127.0.0.1:{hil_port}",
            bus="none",
            gcs=[f"udpin:127.0.0.1:{gcs_port}"],
            param_file=str(tmp_path / "p.json"),
        )
    )


class MavProxy:
    """MAVProxy (sysid 255, the given --default-modules) on udpin:127.0.0.1:port, driven through stdin.

    Every output line is kept in `lines` with its arrival time (monotonic s) at the same index in `times`.
    The process runs in its own session and is killed by its own process group in stop()."""

    def __init__(self, port: int, cwd: str, modules: str) -> None:
        exe = str(Path(sys.executable).with_name("mavproxy.py"))
        self.proc = subprocess.Popen(
            [
                exe,
                f"--master=udpin:127.0.0.1:{port}",
                "--no-state",
                f"--default-modules={modules}",
                "--source-system=255",
            ],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            bufsize=1,
            start_new_session=True,
            cwd=cwd,
        )
        self.lines: list[str] = []
        self.times: list[float] = []
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            self.times.append(time.monotonic())  # before the line: times[i] exists once lines[i] does
            self.lines.append(line.rstrip())

    def send(self, cmd: str) -> int:
        """Send one command; returns the line index to search from for its answer."""
        n = len(self.lines)
        assert self.proc.stdin is not None
        self.proc.stdin.write(cmd + "\n")
        self.proc.stdin.flush()
        return n

    def _search(self, pattern: str, timeout: float, start: int) -> tuple[float, re.Match] | None:
        deadline, rx = time.monotonic() + timeout, re.compile(pattern)
        while time.monotonic() < deadline:
            for i in range(start, len(self.lines)):
                m = rx.search(self.lines[i])
                if m:
                    return self.times[i], m
            time.sleep(0.02)
        return None

    def _fail(self, what: str, timeout: float) -> AssertionError:
        tail = "\n".join(self.lines[-40:])
        return AssertionError(f"MAVProxy did not print {what} in {timeout} s:\n{tail}")

    def wait_for(self, pattern: str, timeout: float, start: int = 0) -> tuple[float, re.Match]:
        """(arrival time, match) of the first line from `start` matching the regex `pattern`."""
        found = self._search(pattern, timeout, start)
        if found is None:
            raise self._fail(f"/{pattern}/", timeout)
        return found

    def find(self, pattern: str, timeout: float, start: int = 0) -> str | None:
        """The first line from `start` matching the regex `pattern`, or None after `timeout` s."""
        found = self._search(pattern, timeout, start)
        return None if found is None else found[1].string

    def expect(self, pattern: str, timeout: float, start: int = 0) -> str:
        """Like find, but AssertionError (with the last lines) when nothing matches."""
        return self.wait_for(pattern, timeout, start)[1].string

    def wait_text(self, text: str, timeout: float, start: int = 0) -> float:
        """Seconds until a line from `start` contains `text` (plain substring); AssertionError after
        `timeout` s."""
        t0 = time.monotonic()
        if self._search(re.escape(text), timeout, start) is None:
            raise self._fail(repr(text), timeout)
        return time.monotonic() - t0

    def stop(self) -> None:
        try:
            os.killpg(self.proc.pid, 9)
        except ProcessLookupError:
            pass
        self.proc.wait(5)


def geo_mission_items(
    waypoints_geo, speed_m_s: float, acceptance_radius_m: float, is_fly_through: bool = False, **fields
) -> list:
    """MAVSDK MissionItems for (lat, lon, relative altitude) waypoints; ``fields`` are further MissionItem
    fields (e.g. yaw_deg)."""
    from mavsdk.plugins.mission import MissionItem

    return [
        MissionItem(
            latitude_deg=lat,
            longitude_deg=lon,
            relative_altitude_m=alt,
            speed_m_s=speed_m_s,
            is_fly_through=is_fly_through,
            acceptance_radius_m=acceptance_radius_m,
            **fields,
        )
        for lat, lon, alt in waypoints_geo
    ]


def ned_mission_items(waypoints_ned, speed_m_s: float, acceptance_radius_m: float, **fields) -> list:
    """MAVSDK MissionItems (stop at each) for waypoints (north, east, down) in m from common.geo's default
    origin; altitude = -down; ``fields`` are further MissionItem fields (e.g. yaw_deg)."""
    from common.geo import DEFAULT_ORIGIN

    geo = [(*DEFAULT_ORIGIN.to_geodetic(n, e, 0.0)[:2], -d) for n, e, d in waypoints_ned]
    return geo_mission_items(geo, speed_m_s, acceptance_radius_m, **fields)


def gcs_stats_config(tmp_path: Path, hil_port: int, udp_ports: list[int], bus: str, **fields):
    """A real-time stack (lockstep off, parameters in tmp_path) with a GCS port on the stack's side
    (udp_ports[0]), a udpin GCS port of the autopilot (udp_ports[1]) and its live stats file; ``fields`` are
    further StackConfig fields. Returns (config, the autopilot's GCS port, the stats file's path)."""
    mp_port, gcs_port = udp_ports
    stats = tmp_path / "ap-stats.json"
    cfg = StackConfig(
        hil_port=hil_port,
        gcs_ports=[mp_port],
        bus=bus,
        lockstep=False,
        param_file=str(tmp_path / "params.json"),
        autopilot_args=["--gcs", f"udpin:127.0.0.1:{gcs_port}", "--stats-file", str(stats)],
        **fields,
    )
    return cfg, gcs_port, stats


class StatusTexts(list):
    """The STATUSTEXTs a GCS heard, in order, with MAVLink 2 chunks (id != 0, 50 characters each but the
    last) joined into one text: call add(m) for every STATUSTEXT message."""

    def __init__(self) -> None:
        super().__init__()
        self._chunks: dict[int, str] = {}

    def add(self, m) -> None:
        if m.id == 0:
            self.append(m.text)
            return
        self._chunks[m.id] = self._chunks.get(m.id, "") + m.text
        if len(m.text) < 50:
            self.append(self._chunks.pop(m.id))


class PymavlinkGcs:
    """A raw pymavlink GCS (sysid 255, compid 190) on udpout:127.0.0.1:port, talking to system 1 comp 1.

    A subclass defines wait(mtype, timeout, cond) (how it polls, sends its heartbeat and what it does at the
    timeout); this class builds the shared exchanges on it. `timeout_s` is the default wait in s."""

    timeout_s: float = 5.0

    def __init__(self, port: int) -> None:
        from pymavlink import mavutil

        self.port = port
        self.conn = mavutil.mavlink_connection(
            f"udpout:127.0.0.1:{port}", source_system=255, source_component=190, dialect="ardupilotmega"
        )

    @property
    def mav(self):
        return self.conn.mav

    def send_heartbeat(self) -> None:
        from pymavlink.dialects.v20 import ardupilotmega as M

        self.mav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0)

    def wait(self, mtype, timeout: float | None = None, cond=None):  # pragma: no cover - subclasses
        raise NotImplementedError

    def command(self, cmd: int, *params: float, timeout: float | None = None) -> int:
        """COMMAND_LONG cmd with up to 7 params (the rest 0); returns the COMMAND_ACK result."""
        p = list(params) + [0.0] * (7 - len(params))
        self.mav.command_long_send(1, 1, cmd, 0, *p)
        t = self.timeout_s if timeout is None else timeout
        return self.wait("COMMAND_ACK", t, cond=lambda m: m.command == cmd).result

    def upload_with(self, n: int, send_item: Callable[[int], None]) -> int:
        """Mission upload of n items: answers each MISSION_REQUEST(_INT) with send_item(seq); returns the
        MISSION_ACK type."""
        from pymavlink.dialects.v20 import ardupilotmega as M

        self.mav.mission_count_send(1, 1, n, M.MAV_MISSION_TYPE_MISSION)
        while True:
            m = self.wait(["MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK"])
            if m.get_type() == "MISSION_ACK":
                return m.type
            send_item(m.seq)

    def download_items(self) -> list:
        """The vehicle's mission as MISSION_ITEM_INT messages (then MISSION_ACK accepted)."""
        from pymavlink.dialects.v20 import ardupilotmega as M

        self.mav.mission_request_list_send(1, 1, M.MAV_MISSION_TYPE_MISSION)
        n = self.wait("MISSION_COUNT").count
        out = []
        for i in range(n):
            self.mav.mission_request_int_send(1, 1, i, M.MAV_MISSION_TYPE_MISSION)
            out.append(self.wait("MISSION_ITEM_INT", cond=lambda m, i=i: m.seq == i))
        self.mav.mission_ack_send(1, 1, 0, M.MAV_MISSION_TYPE_MISSION)
        return out

    def close(self) -> None:
        self.conn.close()


class RecordingGcs(PymavlinkGcs):
    """A PymavlinkGcs that keeps what it hears: a subclass's pump(timeout) reads one message (sending its
    heartbeat when due) and records what it needs, with STATUSTEXTs in ``self.texts`` (StatusTexts) and
    the newest vehicle HEARTBEAT in ``self.hb``; waiting, polling a condition and finding a text come from
    here."""

    def __init__(self, port: int) -> None:
        super().__init__(port)
        self.texts = StatusTexts()
        self.hb = None

    def pump(self, timeout: float = 0.1):  # pragma: no cover - subclasses
        raise NotImplementedError

    def wait(self, mtype, timeout: float = 10.0, cond=None):
        """The next message of type(s) ``mtype`` (and ``cond``) within ``timeout`` s, else AssertionError."""
        types = {mtype} if isinstance(mtype, str) else set(mtype)
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            m = self.pump()
            if m is not None and m.get_type() in types and (cond is None or cond(m)):
                return m
        raise AssertionError(f"no {mtype} in {timeout} s; texts {self.texts[-6:]}")

    def until(self, pred, timeout: float, what: str) -> None:
        """Pump until pred() holds; AssertionError naming ``what`` after ``timeout`` s."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if pred():
                return
            self.pump()
        raise AssertionError(f"{what} not seen in {timeout} s; mode {self.mode()}, texts {self.texts[-6:]}")

    def text(self, *parts: str) -> str | None:
        """The first STATUSTEXT heard that contains every one of ``parts``."""
        return next((t for t in self.texts if all(p in t for p in parts)), None)

    def wait_text(self, *parts: str, timeout: float = 20.0) -> str:
        """Pump until a STATUSTEXT containing every one of ``parts`` is heard; returns it."""
        self.until(lambda: self.text(*parts) is not None, timeout, f"STATUSTEXT {parts}")
        return self.text(*parts)

    def mode(self):
        """The vehicle's mode from its newest HEARTBEAT (PX4's custom_mode), None before one."""
        return None if self.hb is None else get_personality("px4").decode(self.hb.custom_mode)


def quad_stack(
    tmp_path: Path,
    hil_port: int,
    gcs_port: int,
    bus: str,
    controller: str,
    speed_factor: float = 0.0,
    gcs_clock: str = "wall",
) -> Stack:
    """vehicle_sim quad-x + the autopilot (``controller``, PX4 personality) in lockstep at 250 Hz, rotors on
    ``bus``, at most ``speed_factor`` x real time (0: as fast as it runs), the GCS face on ``gcs_clock``
    (autopilot --gcs-clock); params and the truth log (truth.npz) in ``tmp_path``. Started; the caller stops
    it."""
    cfg = StackConfig(
        vehicle="quad-x",
        controller=controller,
        hil_port=hil_port,
        gcs_ports=[gcs_port],
        bus=bus,
        lockstep=True,
        rate_hz=250.0,
        param_file=str(tmp_path / "params.json"),
        truth_log=str(tmp_path / "truth.npz"),
        speed_factor=speed_factor,
        gcs_clock=gcs_clock,
    )
    return Stack(cfg).start()
