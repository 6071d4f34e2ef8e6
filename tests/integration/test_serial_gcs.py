"""The GCS face on a telemetry radio (issue 17, Links): the autopilot's ``--gcs serial:DEVICE:57600`` on one
end of a pty cable with a SiK radio's serial rate (57600 baud: 5.76 kB/s each way) that drops 1 byte in 1000,
pymavlink as the ground station on the other end. The default streams (~3.2 kB/s) plus ATTITUDE at 100 Hz,
which the ground station asks for (SET_MESSAGE_INTERVAL), do not fit the half of the line streams may use
(2.9 kB/s), so they are scaled down and a STATUSTEXT says so; HEARTBEAT keeps its 1 Hz; a command is
acknowledged and the whole parameter list comes through (asked again after a silence, missing ones re-read,
as MAVProxy and QGC do) while the streams run. Real processes: vehicle-sim (HIL over TCP) and the
autopilot."""

from __future__ import annotations

import re
import time

import pytest
from pymavlink import mavutil

from tests.serial_link import PtySerialLink

pytest.importorskip("serial")
pytestmark = [pytest.mark.integration]

BAUD = 57600
DROP = 1e-3  # ~4 % of 40-byte frames lost: a radio at the edge of its range
STREAM_SHARE = 0.5  # autopilot.gcs.link.STREAM_SHARE
ATTITUDE_HZ = 100.0  # asked for by the ground station: streams well over their share whatever the load
STREAMS = {"ATTITUDE", "ATTITUDE_QUATERNION", "GLOBAL_POSITION_INT", "LOCAL_POSITION_NED", "VFR_HUD",
           "SCALED_PRESSURE", "SERVO_OUTPUT_RAW", "NAMED_VALUE_FLOAT", "SYS_STATUS", "BATTERY_STATUS",
           "EXTENDED_SYS_STATE", "GPS_RAW_INT", "MISSION_CURRENT", "HOME_POSITION", "HEARTBEAT",
           "ESC_STATUS", "ESC_INFO"}  # fmt: skip


def _gcs(path: str):
    """pymavlink as a ground station on a lossy line: robust parsing (resync after a broken frame), as
    MAVProxy and QGroundControl do; without it pymavlink stops at the first damaged frame."""
    return mavutil.mavlink_connection(
        path, baud=BAUD, source_system=255, source_component=190, robust_parsing=True
    )


def test_gcs_on_a_57600_radio_gets_scaled_streams_a_statustext_commands_and_parameters(
    spawn, free_tcp_port, tmp_path
):
    with PtySerialLink(tmp_path, BAUD, drop=DROP, seed=17, names=("ttyAP", "ttyRADIO")) as link:
        sim = spawn(
            "-m", "vehicle_sim", "--hil", f"tcp:{free_tcp_port}", "--bus", "none", "--actuators", "mavlink",
            name="vehicle-sim",
        )  # fmt: skip
        sim.wait_for("READY", timeout=30)
        ap = spawn(
            "-m", "autopilot", "--hil", f"tcp:127.0.0.1:{free_tcp_port}", "--bus", "none", "--output",
            "mavlink", "--gcs", link.endpoint("a"), "--params", str(tmp_path / "p.json"), name="autopilot",
        )  # fmt: skip
        ap.wait_for("READY", timeout=30)
        gcs = _gcs(link.path("b"))
        try:
            texts, counts, sizes, t_hb = [], {}, {}, 0.0
            t0 = time.monotonic()
            interval = mavutil.mavlink.MAV_CMD_SET_MESSAGE_INTERVAL
            # 7 s: the scale is set every 2 s of measuring; the rates are counted over the last 3 s
            while time.monotonic() - t0 < 7.0:
                if time.monotonic() - t_hb >= 1.0:
                    gcs.mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_GCS, 8, 0, 0, 0)
                    if time.monotonic() - t0 < 3.0:  # (re)sent: the loss may take one
                        gcs.mav.command_long_send(1, 1, interval, 0, 30, 1e6 / ATTITUDE_HZ, 0, 0, 0, 0, 0)
                    t_hb = time.monotonic()
                m = gcs.recv_match(blocking=True, timeout=0.1)
                if m is None:
                    continue
                if m.get_type() == "STATUSTEXT":
                    texts.append(m.text)
                elif time.monotonic() - t0 >= 4.0 and m.get_type() in STREAMS:
                    counts[m.get_type()] = counts.get(m.get_type(), 0) + 1
                    sizes[m.get_type()] = sizes.get(m.get_type(), 0) + len(m.get_msgbuf())
            pattern = r"Telemetry at (\d+)% rate: 57600 baud"
            if not any(re.search(pattern, t) for t in texts):  # the loss took it: a GCS that talks again
                time.sleep(2.2)  # after a silence is told again
                gcs.mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_GCS, 8, 0, 0, 0)
                m = gcs.recv_match(type="STATUSTEXT", blocking=True, timeout=3)
                texts.append(m.text if m is not None else "")
            match = next((re.search(pattern, t) for t in texts if re.search(pattern, t)), None)
            assert match, (texts, counts)
            scale = int(match.group(1)) / 100
            assert 0.3 < scale < 0.9
            assert 2 <= counts["HEARTBEAT"] <= 4  # 1 Hz over 3 s: never thinned
            assert 0.5 * 3 * ATTITUDE_HZ * scale <= counts["ATTITUDE"] <= 3 * ATTITUDE_HZ * 0.9
            stream_bps = sum(sizes.values()) / 3.0
            assert stream_bps <= STREAM_SHARE * BAUD / 10 * 1.15, sizes  # the streams keep to their share

            # a command round trip while the streams run
            gcs.mav.command_long_send(1, 1, mavutil.mavlink.MAV_CMD_REQUEST_MESSAGE, 0, 148, 0, 0, 0, 0, 0, 0)
            ack = gcs.recv_match(type="COMMAND_ACK", blocking=True, timeout=5)
            for _ in range(2):  # one retry, as a GCS would, when the loss hit the command or its ack
                if ack is not None:
                    break
                gcs.mav.command_long_send(
                    1, 1, mavutil.mavlink.MAV_CMD_REQUEST_MESSAGE, 0, 148, 0, 0, 0, 0, 0, 0
                )
                ack = gcs.recv_match(type="COMMAND_ACK", blocking=True, timeout=5)
            assert ack is not None and ack.command == mavutil.mavlink.MAV_CMD_REQUEST_MESSAGE

            # the parameter list, then the ones the loss took, read one by one
            got: dict[int, str] = {}
            total = None
            gcs.mav.param_request_list_send(1, 1)
            deadline = time.monotonic() + 20.0
            quiet = time.monotonic()
            while time.monotonic() < deadline:
                m = gcs.recv_match(type="PARAM_VALUE", blocking=True, timeout=0.2)
                if m is not None:
                    total = m.param_count
                    got[m.param_index] = m.param_id
                    quiet = time.monotonic()
                    if len(got) == total:
                        break
                elif time.monotonic() - quiet > 1.0:
                    if total is None:  # the loss took the request (or every answer so far): ask again,
                        gcs.mav.param_request_list_send(1, 1)  # as QGC and MAVProxy do after a silence
                    else:
                        for idx in sorted(set(range(total)) - set(got))[:10]:
                            gcs.mav.param_request_read_send(1, 1, b"", idx)
                    quiet = time.monotonic()
            assert total and len(got) == total, f"{len(got)} of {total} parameters"
        finally:
            gcs.close()
        ap.stop()
        sim.stop()
        assert link.stats["ab"].dropped > 0  # the loss hit the telemetry (the uplink is too small)
