"""Fly PX4 SITL on vehicle_sim over MAVLink (pymavlink): modes, arming, sticks, the EKF origin, missions.

``Px4Link`` is a ground station on PX4's API port (hil.run.px4: PX4 sends to ``api_port``, we listen there
and answer to where its datagrams come from). Used by the gated tests (tests/integration/test_px4_sitl.py)
and the comparison (hil.papers.px4_compare).

PX4's clock is vehicle_sim's in lockstep: ``t_px4`` (s) is the newest time_boot_ms seen, i.e. sim time, so
windows measured here index the simulator's truth log directly.

PX4 facts used (read in PX4-Autopilot, src/modules/mavlink/mavlink_receiver.cpp and
src/modules/uuv_att_control): MANUAL_CONTROL x -> pitch stick, y -> roll, z 0..1000 -> throttle (500 = 0),
r -> yaw; in MANUAL with UUV_STICK_MODE 0 (airframe 1022's default) the UUV maps pitch stick to surge
thrust, roll stick to sway, throttle to heave (up for throttle > 0) and yaw stick to yaw torque. Its
estimator flies on external vision alone (no GNSS), so it has no global origin until one is set
(SET_GPS_GLOBAL_ORIGIN); missions are in lat/lon and need it.
"""

from __future__ import annotations

import time

from pymavlink import mavutil

from common.geo import DEFAULT_ORIGIN, GeoOrigin

# PX4 custom main modes (px4_custom_mode.h) and AUTO sub modes
PX4_MODES = {"MANUAL": (1, 0), "ALTCTL": (2, 0), "POSCTL": (3, 0), "MISSION": (4, 4), "LOITER": (4, 3)}
PX4_MODES.update({"ACRO": (5, 0), "OFFBOARD": (6, 0), "STABILIZED": (7, 0)})


class Px4Error(RuntimeError):
    """PX4 did not do what was asked (one line)."""


class Px4Link:
    def __init__(self, api_port: int, timeout_s: float = 60.0) -> None:
        self.m = mavutil.mavlink_connection(
            f"udpin:127.0.0.1:{api_port}", source_system=245, dialect="common"
        )
        self.t_px4 = 0.0
        self.last: dict[str, object] = {}
        hb = self.m.wait_heartbeat(timeout=timeout_s)
        if hb is None:
            raise Px4Error(f"no HEARTBEAT from PX4 on udp {api_port} in {timeout_s:g} s")
        self.sys, self.comp = self.m.target_system, self.m.target_component

    def close(self) -> None:
        self.m.close()

    # -- receive
    def pump(self, duration_s: float = 0.0) -> None:
        """Read what arrived for duration_s wall s (at least once), keeping the newest of each type."""
        end = time.monotonic() + duration_s
        while True:
            msg = self.m.recv_match(
                blocking=duration_s > 0, timeout=max(0.0, min(0.05, end - time.monotonic()))
            )
            while msg is not None:
                self._take(msg)
                msg = self.m.recv_match(blocking=False)
            if time.monotonic() >= end:
                return

    def _take(self, msg) -> None:
        kind = msg.get_type()
        self.last[kind] = msg
        tb = getattr(msg, "time_boot_ms", None)
        if tb is not None and kind != "HEARTBEAT":
            self.t_px4 = max(self.t_px4, tb / 1000.0)

    def wait(self, cond, timeout_s: float, what: str, tick=None) -> None:
        """Pump until cond() is true; ``tick()`` is called between reads (sticks, heartbeats)."""
        end = time.monotonic() + timeout_s
        while not cond():
            if time.monotonic() > end:
                raise Px4Error(f"PX4: {what} not within {timeout_s:g} s ({self.statustext()})")
            if tick is not None:
                tick()
            self.pump(0.05)

    def statustext(self) -> str:
        st = self.last.get("STATUSTEXT")
        return f"last STATUSTEXT: {st.text!r}" if st is not None else "no STATUSTEXT"

    def sim_time_after(self, dt_s: float, tick=None, timeout_s: float = 120.0) -> float:
        """Pump (calling tick) until PX4's clock advanced dt_s; returns the new PX4 time (s)."""
        t0 = self.t_px4
        self.wait(lambda: self.t_px4 >= t0 + dt_s, timeout_s, f"clock +{dt_s:g} s", tick)
        return self.t_px4

    # -- send
    def heartbeat(self) -> None:
        self.m.mav.heartbeat_send(
            mavutil.mavlink.MAV_TYPE_GCS, mavutil.mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0
        )

    def command(self, cmd: int, *params: float) -> None:
        p = [float(x) for x in params] + [0.0] * (7 - len(params))
        self.m.mav.command_long_send(self.sys, self.comp, cmd, 0, *p)

    def set_mode(self, name: str, timeout_s: float = 30.0, tick=None) -> None:
        main, sub = PX4_MODES[name]
        want = (main << 16) | (sub << 24)

        def ok() -> bool:
            hb = self.last.get("HEARTBEAT")
            return hb is not None and (hb.custom_mode & 0xFFFF0000) == want

        def again() -> None:
            if tick is not None:
                tick()
            self.command(mavutil.mavlink.MAV_CMD_DO_SET_MODE, 1, main, sub)

        self.wait(ok, timeout_s, f"mode {name}", again)

    def armed(self) -> bool:
        hb = self.last.get("HEARTBEAT")
        return hb is not None and bool(hb.base_mode & mavutil.mavlink.MAV_MODE_FLAG_SAFETY_ARMED)

    def arm(self, timeout_s: float = 60.0, tick=None) -> None:
        def again() -> None:
            if tick is not None:
                tick()
            self.command(mavutil.mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)

        self.wait(self.armed, timeout_s, "arm", again)

    def sticks(self, x: int = 0, y: int = 0, z: int = 500, r: int = 0) -> None:
        """MANUAL_CONTROL (module doc): x surge, y sway, z heave (500 = none, > 500 up), r yaw."""
        self.m.mav.manual_control_send(self.sys, int(x), int(y), int(z), int(r), 0)

    def set_origin(self, origin: GeoOrigin = DEFAULT_ORIGIN) -> None:
        """The EKF origin = vehicle_sim's NED origin (its lat/lon home), so mission lat/lon meet our NED."""
        self.m.mav.set_gps_global_origin_send(
            self.sys, round(origin.lat_deg * 1e7), round(origin.lon_deg * 1e7), round(origin.alt_m * 1000)
        )

    def upload_mission(
        self, waypoints_ned, origin: GeoOrigin = DEFAULT_ORIGIN, accept_m: float = 0.3
    ) -> None:
        """Mission items (MISSION_ITEM_INT, NAV_WAYPOINT, frame GLOBAL_RELATIVE_ALT: altitude = -depth) of
        NED waypoints (m) around ``origin``; Px4Error when PX4 does not accept them."""
        items = []
        for n, e, d in waypoints_ned:
            lat, lon, _alt = origin.to_geodetic(float(n), float(e), float(d))
            items.append((round(lat * 1e7), round(lon * 1e7), -float(d)))
        mav = mavutil.mavlink
        self.m.mav.mission_count_send(self.sys, self.comp, len(items), mav.MAV_MISSION_TYPE_MISSION)
        end = time.monotonic() + 30.0
        while time.monotonic() < end:
            msg = self.m.recv_match(
                type=["MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK"], timeout=1.0
            )
            if msg is None:
                continue
            if msg.get_type() == "MISSION_ACK":
                if msg.type != mav.MAV_MISSION_ACCEPTED:
                    raise Px4Error(f"PX4 refused the mission (MISSION_ACK type {msg.type})")
                return
            lat, lon, alt = items[msg.seq]
            frame, kind = mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, mav.MAV_CMD_NAV_WAYPOINT
            self.m.mav.mission_item_int_send(
                self.sys, self.comp, msg.seq, frame, kind, int(msg.seq == 0), 1,
                0.0, accept_m, 0.0, float("nan"), lat, lon, alt, mav.MAV_MISSION_TYPE_MISSION,
            )  # fmt: skip
        raise Px4Error("PX4 did not finish the mission upload in 30 s")
