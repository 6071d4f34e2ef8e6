"""The seed-004 delivery through the real stack: `python -m hil.papers.seed004_hil [--wind paper|none] [--out
DIR]`.

Two processes on hil.run.stack.Stack (vehicle_sim quad-x and the autopilot with stsmc at 250 Hz, lockstep, the
rotors and the gripper on an mcast: CAN bus); this runner is the GCS over MAVLink (pymavlink). The
checkpoints CP0..CP4 of the scenario (paper z-up -> NED) go up as a mission of LOCAL_NED waypoints with the
three DO_GRIPPER releases where Table 1 puts them (after CP1; 1 s into the hold at CP2; 2 s into the hold at
CP3), so the release times follow the flight, not a clock. The paper's wind starts at sim time T0 (calm
before, vehicle_sim.physics.wind.PaperWind), the mission starts (arm + MISSION_START) at the autopilot's
time T0 - the wind's t = 0 is the take-off from the ground, as in-process.

Recorded: the autopilot's mass estimate (NAMED_VALUE_FLOAT ``sts_mhat``, stamped with its time_boot_ms:
the sim clock in lockstep) and the truth mass (the simulator's truth log, column ``mass_kg``). Metrics per
release (the truth log's mass steps): convergence time (first time after which |m_hat/m - 1| stays within
the tolerance until the next release; inf = never), the largest and the mean relative error from
``window_after_s`` after the release to the next one. Errors: SystemExit with one line.
"""

from __future__ import annotations

import argparse
import json
import math
import socket
import time
from pathlib import Path

import numpy as np

from autopilot.guidance.mission_items import MissionItem
from bridge.can.mcast import claim_bus
from common.geo import DEFAULT_ORIGIN
from hil.run.stack import Stack, StackConfig
from hil.scenarios.delivery import load_delivery

MAV_FRAME_MISSION = 2
MAV_FRAME_GLOBAL_RELATIVE_ALT_INT = 6
MAV_CMD_NAV_WAYPOINT = 16
MAV_CMD_DO_CHANGE_SPEED = 178
MAV_CMD_DO_GRIPPER = 211
MAV_CMD_COMPONENT_ARM_DISARM = 400
MAV_CMD_MISSION_START = 300
MAV_CMD_SET_MESSAGE_INTERVAL = 511
NAMED_VALUE_FLOAT_ID = 251
GRIPPER_RELEASE = 0


def delivery_mission(checkpoints_zup, holds_s=(0.0, 0.0, 1.0, 2.0, 8.0), speed=0.5) -> list[MissionItem]:
    """Mission items: cruise speed, then per checkpoint a waypoint (paper z-up x, y, z -> north x, east -y,
    relative altitude z; hold holds_s[i] s) and a DO_GRIPPER release after CP1, CP2 and CP3 (they run when
    the waypoint is reached and its hold is over)."""

    items: list[MissionItem] = [
        MissionItem(0, MAV_FRAME_MISSION, MAV_CMD_DO_CHANGE_SPEED, param1=1.0, param2=speed, param3=-1.0)
    ]
    for i, (x, y, z) in enumerate(checkpoints_zup):
        lat, lon, _ = DEFAULT_ORIGIN.to_geodetic(float(x), -float(y), 0.0)
        items.append(
            MissionItem(
                len(items),
                MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                MAV_CMD_NAV_WAYPOINT,
                param1=holds_s[i],
                param2=0.3,
                param4=math.nan,
                x=round(lat * 1e7),
                y=round(lon * 1e7),
                z=float(z),
            )
        )
        if i in (1, 2, 3):
            items.append(
                MissionItem(
                    len(items), MAV_FRAME_MISSION, MAV_CMD_DO_GRIPPER, param1=1.0, param2=GRIPPER_RELEASE
                )
            )
    return items


def release_times(t: np.ndarray, mass: np.ndarray) -> list[float]:
    """Sim times (s) at which the truth mass steps down."""
    idx = np.nonzero(np.diff(mass) < -1e-6)[0]
    return [float(t[i + 1]) for i in idx]


def mass_metrics(
    t_hat: np.ndarray,
    m_hat: np.ndarray,
    t_truth: np.ndarray,
    m_truth: np.ndarray,
    tol: float = 0.05,
    window_after_s: float = 2.0,
) -> dict:
    """Per release of the truth log: convergence time (s, inf = never), max and mean relative error (from
    window_after_s after it to the next release or the end of the estimate record); plus the same for the
    hover before the first release (from 2 s after the first estimate sample after take-off)."""
    rel = release_times(t_truth, m_truth)
    truth_at = np.interp(t_hat, t_truth, m_truth)  # step: close enough at 50 Hz telemetry vs 250 Hz truth
    err = m_hat / truth_at - 1.0
    ends = [*rel[1:], float(t_hat[-1])]
    out = {"releases_s": rel, "convergence_s": [], "max_error": [], "mean_error": []}
    for t0, t1 in zip(rel, ends):
        seg = (t_hat > t0 + 0.02) & (t_hat < t1 - 0.02)
        ts, es = t_hat[seg], err[seg]
        bad = np.nonzero(np.abs(es) > tol)[0]
        if not len(ts):
            conv = math.inf
        elif not len(bad):
            conv = 0.0
        elif bad[-1] == len(ts) - 1:
            conv = math.inf
        else:
            conv = float(ts[bad[-1] + 1] - t0)
        w = seg & (t_hat >= t0 + window_after_s)
        out["convergence_s"].append(conv)
        out["max_error"].append(float(np.max(np.abs(err[w]))) if w.any() else math.nan)
        out["mean_error"].append(float(np.mean(err[w])) if w.any() else math.nan)
    return out


def tracking_rmse(t: np.ndarray, eta: np.ndarray, checkpoints_zup, t_from: float) -> dict:
    """Truth tracking errors of the delivery from t_from (s) on: z against the checkpoints' altitude (all
    the same in the scenario: the mission holds it on every leg; NED z = -altitude) and the horizontal
    distance to the checkpoint polyline (paper z-up x, y -> north x, east -y), RMS in m. The HIL mission's
    own reference (guidance timing) is not on the wire, so the path, not a time-stamped set-point, is the
    reference; the mass estimate enters through z."""
    cps = np.array([(float(x), -float(y), -float(z)) for x, y, z in checkpoints_zup])
    sel = t >= t_from
    z_ref = float(np.mean(cps[:, 2]))
    ez = eta[sel, 2] - z_ref
    p = eta[sel, :2]
    d = np.full(len(p), np.inf)
    for a, b in zip(cps[:-1, :2], cps[1:, :2]):
        ab = b - a
        u = np.clip(((p - a) @ ab) / max(float(ab @ ab), 1e-12), 0.0, 1.0)
        d = np.minimum(d, np.linalg.norm(p - (a + u[:, None] * ab), axis=1))
    return {"z": float(np.sqrt(np.mean(ez**2))), "xy_path": float(np.sqrt(np.mean(d**2))), "from_s": t_from}


def _free_port(kind: int) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class _Gcs:
    """pymavlink GCS on the autopilot's GCS port; records every sts_mhat / sts_w8 with its time_boot_ms."""

    def __init__(self, port: int) -> None:
        from pymavlink import mavutil

        self.conn = mavutil.mavlink_connection(
            f"udpin:127.0.0.1:{port}", source_system=255, source_component=190, dialect="common"
        )
        self.series: dict[str, list[tuple[float, float]]] = {
            "sts_mhat": [],
            "sts_w8": [],
            "sts_mref": [],
            "sts_u1": [],
        }
        self.t_ap = -1.0  # the autopilot's newest time_boot_ms (s)
        self._hb = 0.0

    def pump(self, timeout: float = 0.05):
        if time.monotonic() - self._hb > 0.5:
            self.conn.mav.heartbeat_send(6, 8, 0, 0, 0)  # GCS, INVALID
            self._hb = time.monotonic()
        m = self.conn.recv_match(blocking=True, timeout=timeout)
        if m is None or m.get_srcSystem() != 1:
            return None
        tb = getattr(m, "time_boot_ms", None)
        if tb is not None:
            self.t_ap = max(self.t_ap, tb / 1000.0)
        if m.get_type() == "NAMED_VALUE_FLOAT" and m.name in self.series:
            self.series[m.name].append((m.time_boot_ms / 1000.0, float(m.value)))
        return m

    def wait(self, types: set[str], timeout: float, pred=None):
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            m = self.pump()
            if m is not None and m.get_type() in types and (pred is None or pred(m)):
                return m
        raise SystemExit(f"seed004-hil: no {'/'.join(sorted(types))} from the autopilot in {timeout:g} s")

    def command(self, cmd: int, *params: float) -> None:
        p = list(params) + [0.0] * (7 - len(params))
        self.conn.mav.command_long_send(1, 1, cmd, 0, *p)
        ack = self.wait({"COMMAND_ACK"}, 15.0, lambda m: m.command == cmd)
        if ack.result != 0:
            raise SystemExit(f"seed004-hil: command {cmd} refused (MAV_RESULT {ack.result})")

    def upload(self, items: list[MissionItem]) -> None:
        self.conn.mav.mission_count_send(1, 1, len(items), 0)
        while True:
            m = self.wait({"MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK"}, 15.0)
            if m.get_type() == "MISSION_ACK":
                if m.type != 0:
                    raise SystemExit(f"seed004-hil: mission upload refused (MAV_MISSION_RESULT {m.type})")
                return
            it = items[m.seq]
            self.conn.mav.mission_item_int_send(
                1, 1, it.seq, it.frame, it.command, int(it.seq == 0), it.autocontinue,
                it.param1, it.param2, it.param3, it.param4, it.x, it.y, it.z, 0,
            )  # fmt: skip

    def close(self) -> None:
        self.conn.close()


def _fly(gcs: _Gcs, sc, t0_s: float, flight_s: float) -> float:
    """As the GCS: ask for the estimate at 100 Hz, upload the mission, arm just before t0_s (autopilot
    clock), start the mission at t0_s and record flight_s of it. Returns the mission start (autopilot s)."""
    gcs.wait({"HEARTBEAT"}, 60.0)
    gcs.command(MAV_CMD_SET_MESSAGE_INTERVAL, NAMED_VALUE_FLOAT_ID, 10_000)  # 100 Hz of the estimate
    gcs.upload(delivery_mission(sc.checkpoints))
    gcs.wait({"ATTITUDE"}, 30.0)
    if gcs.t_ap > t0_s - 0.5:
        raise SystemExit(
            f"seed004-hil: the autopilot clock passed {t0_s - 0.5:g} s before arming; raise --t0"
        )
    while gcs.t_ap < t0_s - 0.5:
        gcs.pump()
    gcs.command(MAV_CMD_COMPONENT_ARM_DISARM, 1.0)
    while gcs.t_ap < t0_s:
        gcs.pump()
    gcs.command(MAV_CMD_MISSION_START, 0.0, 0.0)
    t_start = gcs.t_ap
    while gcs.t_ap < t_start + flight_s:
        gcs.pump()
    return t_start


def run_hil_delivery(
    out: Path,
    wind: str = "paper",
    t0_s: float = 10.0,
    flight_s: float = 24.0,
    gains: dict[str, float] | None = None,
    bus: str | None = None,
    scenario="seed004-delivery",
    hil_port: int | None = None,
    gcs_port: int | None = None,
) -> dict:
    """Fly the delivery through the stack; writes out/hil.npz and out/hil_metrics.json, returns the metrics.
    wind: "paper" (starts at sim t0_s) or "none". flight_s: sim s after the mission start to record."""

    sc = load_delivery(scenario) if isinstance(scenario, str) else scenario
    out.mkdir(parents=True, exist_ok=True)
    params = out / "autopilot.params.json"
    params.write_text(json.dumps(gains if gains is not None else {"STS_DIST": 1.0}))
    gcs_port = gcs_port or _free_port(socket.SOCK_DGRAM)
    claim = None if bus else claim_bus()  # a bus of this run alone (bridge.can.mcast.BusClaim)
    cfg = StackConfig(
        vehicle=sc.vehicle,
        controller="stsmc",
        hil_port=hil_port or _free_port(socket.SOCK_STREAM),
        gcs_ports=[gcs_port],
        bus=bus or claim.spec,
        lockstep=True,
        rate_hz=250.0,
        param_file=str(params),
        truth_log=str(out / "truth.npz"),
        sim_args=["--wind", f"paper@{t0_s:g}" if wind == "paper" else "none"],
    )
    stack = Stack(cfg).start()
    gcs = _Gcs(gcs_port)
    wall0 = time.monotonic()
    try:
        t_start = _fly(gcs, sc, t0_s, flight_s)
    finally:
        gcs.close()
        stack.stop()
        if claim is not None:
            claim.close()
    wall = time.monotonic() - wall0
    truth = np.load(out / "truth.npz")
    mh = np.array(gcs.series["sts_mhat"])
    w8 = np.array(gcs.series["sts_w8"]) if gcs.series["sts_w8"] else np.zeros((0, 2))
    keep = mh[:, 0] >= t_start
    t_hat, m_hat = mh[keep, 0], mh[keep, 1]
    met = mass_metrics(t_hat, m_hat, truth["t"], truth["mass_kg"], sc.tolerance, sc.window_after_s)
    met.update(wind=wind, t0_s=t0_s, mission_start_s=t_start, wall_s=wall, samples=int(keep.sum()))
    # tracking from when the climb first reached the checkpoint altitude (within 0.3 m)
    alt = -float(np.mean([c[2] for c in sc.checkpoints]))
    up = np.nonzero((truth["t"] >= t_start) & (np.abs(truth["eta"][:, 2] - alt) < 0.3))[0]
    t_from = float(truth["t"][up[0]]) if len(up) else t_start
    met["rmse"] = tracking_rmse(truth["t"], truth["eta"], sc.checkpoints, t_from)
    np.savez(
        out / "hil.npz",
        t_hat=t_hat,
        m_hat=m_hat,
        w8=w8,
        mref=np.array(gcs.series["sts_mref"]),
        u1=np.array(gcs.series["sts_u1"]),
        forces=truth["thruster_forces"],
        t_truth=truth["t"],
        m_truth=truth["mass_kg"],
        eta=truth["eta"],
    )
    (out / "hil_metrics.json").write_text(json.dumps(met, indent=1, default=float))
    return met


def write_hil_report(sc, met: dict, out: Path) -> None:
    """out/report.md: the HIL mass figures and a plot of m_hat against the truth (mass.png)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    d = np.load(out / "hil.npz")
    t0 = met["mission_start_s"]
    fig, ax = plt.subplots(figsize=(8, 3.5))
    ax.plot(d["t_truth"] - t0, d["m_truth"], "k-", label="truth (simulator)")
    ax.plot(d["t_hat"] - t0, d["m_hat"], "b-", lw=0.8, label="sts_mhat (autopilot, NAMED_VALUE_FLOAT)")
    ax.set_xlim(0, float(d["t_hat"][-1] - t0))
    ax.set_xlabel("s after mission start")
    ax.set_ylabel("mass (kg)")
    ax.set_title(f"{sc.name} through the stack (wind {met['wind']})")
    ax.legend()
    ax.grid(True)
    fig.tight_layout()
    fig.savefig(out / "mass.png", dpi=100)
    plt.close(fig)
    f = lambda xs, fmt: ", ".join("never" if not math.isfinite(x) else format(x, fmt) for x in xs)  # noqa: E731
    lines = [
        f"# {sc.name} through the stack (HIL)",
        "",
        f"Simulator + autopilot in lockstep (stsmc at 250 Hz, mcast CAN), the checkpoints as a mission with "
        f"DO_GRIPPER items; wind {met['wind']} from the mission start. {met['wall_s']:.0f} s wall.",
        "",
        "| release at (s after start) | convergence (s) | max error (%) | mean error (%) |",
        "|---|---|---|---|",
    ]
    for i, rt in enumerate(met["releases_s"]):
        lines.append(
            f"| {rt - t0:.1f} | {f([met['convergence_s'][i]], '.2f')} | {100 * met['max_error'][i]:.1f} | "
            f"{100 * met['mean_error'][i]:+.1f} |"
        )
    rm = met.get("rmse")
    if rm:
        lines += [
            "",
            f"Truth tracking from {rm['from_s'] - t0:.1f} s after the start (climb done): altitude "
            f"RMSE {rm['z']:.3f} m, horizontal distance to the checkpoint path {rm['xy_path']:.3f} m (RMS).",
        ]
    lines += ["", "![mass](mass.png)", ""]
    (out / "report.md").write_text("\n".join(lines))


def summary(met: dict) -> str:
    rel = ", ".join(f"{t - met['mission_start_s']:.1f}" for t in met["releases_s"])
    conv = ", ".join("never" if not math.isfinite(c) else f"{c:.2f}" for c in met["convergence_s"])
    mx = ", ".join(f"{100 * e:.1f}" for e in met["max_error"])
    mean = ", ".join(f"{100 * e:+.1f}" for e in met["mean_error"])
    rm = met.get("rmse", {})
    track = f"; RMSE z {rm['z']:.3f} m, path {rm['xy_path']:.3f} m" if rm else ""
    return (
        f"wind {met['wind']}: releases at {rel} s after the start; convergence {conv} s; max error {mx} %; "
        f"mean error {mean} %{track} ({met['wall_s']:.0f} wall s)"
    )


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m hil.papers.seed004_hil", description=__doc__.splitlines()[0])
    ap.add_argument("--wind", choices=("paper", "none"), default="paper")
    ap.add_argument("--t0", type=float, default=10.0, help="sim s at which the wind and the mission start")
    ap.add_argument("--flight", type=float, default=24.0, help="sim s recorded after the mission start")
    ap.add_argument("--gain", action="append", default=[], metavar="NAME=VALUE", help="stsmc gain (repeat)")
    ap.add_argument("--out", type=Path, default=Path("runs/seed004-delivery-hil"))
    a = ap.parse_args(argv)
    gains = {"STS_DIST": 1.0}
    for g in a.gain:
        k, _, v = g.partition("=")
        try:
            gains[k.strip()] = float(v)
        except ValueError:
            raise SystemExit(f"--gain {g!r}: use NAME=NUMBER, e.g. STS_DIST=1") from None
    met = run_hil_delivery(a.out, a.wind, a.t0, a.flight, gains)
    print(f"seed004-hil: {summary(met)}; run folder {a.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
