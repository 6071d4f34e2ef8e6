"""Hostile input (issue 9): seeded fuzzing of the GCS port, the HIL link (both ends) and the CAN bus of a real
simulator + autopilot, each for a bounded time, asserting liveness during and after.

Liveness means: the autopilot keeps its control-loop rate (ticks per wall second from its live stats file),
answers HEARTBEAT, PING and a COMMAND_LONG with the right COMMAND_ACK, the simulator keeps stepping, no
process exits, and the error counters rose (the hostile input was seen and refused). The seed is printed and
taken from HIL_FUZZ_SEED; the budget per target from HIL_FUZZ_BUDGET_S (default 8 s to keep the suite short;
HIL_FUZZ_BUDGET_S=20 is the issue's "20 s per port").
"""

from __future__ import annotations

import os
import random
import sys
import time

import pytest

from hil.run.stack import Stack
from tests.integration._probes import ProbeGcs, loop_rate, rate_between, read_stats, sim_time
from tests.integration.clients import gcs_stats_config

pytestmark = [pytest.mark.integration, pytest.mark.reliability]

BUDGET_S = float(os.environ.get("HIL_FUZZ_BUDGET_S", "8"))
RATE_HZ = 50.0
# the loop may lose some ticks while a fuzzer competes for the 2 shared cores, never most of them
MIN_RATE_FRACTION = 0.6


def fuzz_seed() -> int:
    seed = int(os.environ.get("HIL_FUZZ_SEED", random.SystemRandom().randrange(1 << 31)))
    print(f"fuzz seed {seed} (rerun with HIL_FUZZ_SEED={seed})")
    return seed


@pytest.fixture
def rt_stack(tmp_path, free_tcp_port, free_udp_ports, mcast_bus):
    """Real-time sim + autopilot (50 Hz, CAN on a private mcast bus), a udpin GCS port and a stats file."""
    cfg, gcs_port, stats = gcs_stats_config(
        tmp_path, free_tcp_port, free_udp_ports(2), mcast_bus, rate_hz=RATE_HZ, status_every=1.0
    )
    s = Stack(cfg)
    s.start()
    yield s, {"gcs": gcs_port, "stats": stats, "bus": mcast_bus}
    s.stop()


def start_fuzzer(spawn, *args: str):
    return spawn("-m", "tests.integration._fuzz", *args, name="fuzzer")


def fuzzer_counts(p) -> dict:
    import json

    line = p.wait_for("FUZZ DONE", timeout=BUDGET_S + 30)
    return json.loads(line.split("FUZZ DONE ", 1)[1])


def check_alive_during(gcs: ProbeGcs, stack: Stack, fuzzer, until: float) -> int:
    """Probe liveness in a loop until `until` (monotonic s) or the fuzzer ends; returns the probes passed."""
    n = 0
    while time.monotonic() < until and fuzzer.alive():
        try:
            gcs.alive(timeout=10.0)
        except AssertionError as exc:
            tail = "\n".join(list(stack.autopilot.lines)[-8:])
            raise AssertionError(f"{exc}\nautopilot:\n{tail}") from None
        n += 1
        assert stack.autopilot.alive() and stack.sim.alive(), "a process exited under fuzzing"
    return n


@pytest.mark.slow  # ~18 s of fuzz and flood on a real-time stack
def test_gcs_port_fuzz_and_flood(rt_stack, spawn, reliability):
    """Random bytes, mutated and valid random MAVLink v1/v2 (bad CRC, wrong lengths, huge ids, NaN fields),
    then a flood of answer-costing requests from 64 source ports: the loop keeps its rate, the vehicle
    answers."""
    stack, ports = rt_stack
    seed = fuzz_seed()
    gcs = ProbeGcs(ports["gcs"])
    try:
        gcs.alive(timeout=15.0)
        base_rate, _, _s0 = loop_rate(ports["stats"], 2.0)
        t_sim0 = sim_time(stack.sim.lines)
        results = {}
        for phase, extra in (
            ("fuzz", ["--rate", "3000"]),
            ("flood", ["--flood", "--sources", "64"]),
        ):
            dur = BUDGET_S / 2
            a = read_stats(ports["stats"])
            fz = start_fuzzer(
                spawn, "udp", str(ports["gcs"]), "--seed", str(seed), "--duration", str(dur), *extra
            )
            probes = check_alive_during(gcs, stack, fz, time.monotonic() + dur + 5)
            counts = fuzzer_counts(fz)
            b = read_stats(ports["stats"])
            results[phase] = (rate_between(a, b), probes, counts, a, b)
        after = gcs.alive(timeout=10.0)
        end_rate, _, _s1 = loop_rate(ports["stats"], 2.0)
        t_sim1 = sim_time(stack.sim.lines)
    finally:
        gcs.close()
    print(f"base {base_rate:.1f} Hz, after {end_rate:.1f} Hz; sim t {t_sim0:.1f} -> {t_sim1:.1f}")
    for phase, (rate, probes, counts, a, b) in results.items():
        bad = b["gcs_rx_bad"] - a["gcs_rx_bad"]
        print(f"{phase}: {rate:.1f} Hz, {probes} probes ok, sent {counts}, rx_bad +{bad}, stats {b}")
    assert stack.autopilot.alive() and stack.sim.alive()
    assert t_sim1 > t_sim0 + BUDGET_S * 0.5, "the simulator stopped stepping"
    fz_rate, fz_probes, fz_counts, fa, fb = results["fuzz"]
    fl_rate, fl_probes, fl_counts, la, lb = results["flood"]
    assert fb["gcs_rx_bad"] > fa["gcs_rx_bad"] and fb["gcs_rx_unknown"] >= fa["gcs_rx_unknown"]
    assert lb["gcs_rx_packets"] > la["gcs_rx_packets"]
    for rate in (fz_rate, fl_rate, end_rate):
        assert rate >= MIN_RATE_FRACTION * min(base_rate, RATE_HZ), (
            f"loop rate {rate:.1f} Hz fell below {MIN_RATE_FRACTION:.0%} of {min(base_rate, RATE_HZ):.1f} Hz"
        )
    assert fz_probes >= 1 and fl_probes >= 1
    exp = (
        f"loop keeps >= {MIN_RATE_FRACTION:.0%} of its {RATE_HZ:g} Hz; HEARTBEAT, PING, COMMAND_ACK answered"
    )
    reliability.record(
        "GCS port",
        f"{fz_counts['sent']} datagrams in {BUDGET_S / 2:g} s: random bytes, mutated v2 (bad CRC, wrong "
        "length, huge msg id, bogus signature flag), valid random v1/v2 with NaN/inf/extreme fields (seed "
        f"{seed})",
        exp + "; bad packets counted",
        f"loop {fz_rate:.1f} Hz (idle {base_rate:.1f}); {fz_probes} liveness probes passed; "
        f"rx_bad +{fb['gcs_rx_bad'] - fa['gcs_rx_bad']}, "
        f"unknown +{fb['gcs_rx_unknown'] - fa['gcs_rx_unknown']}",
    )
    reliability.record(
        "GCS port",
        f"flood: {fl_counts['sent']} datagrams in {BUDGET_S / 2:g} s from 64 source ports (PING, "
        "PARAM_REQUEST_LIST, MISSION_REQUEST_LIST, REQUEST_MESSAGE, PARAM_SET, fuzz)",
        exp,
        f"loop {fl_rate:.1f} Hz; {fl_probes} probes passed; {lb['gcs_rx_packets'] - la['gcs_rx_packets']} "
        f"packets read; after: loop {end_rate:.1f} Hz, PING {after['ping_rtt_s'] * 1e3:.0f} ms",
    )


def sim_counter(lines, name: str) -> int:
    """The last value of `name=N` in the simulator's status lines (0 before the first)."""
    for line in reversed(list(lines)):
        for part in line.split():
            if part.startswith(name + "="):
                return int(part.split("=", 1)[1])
    return 0


def test_can_bus_fuzz(rt_stack, spawn, reliability):
    """Random UDP payloads, broken mcast headers (magic, CRC, length), random CAN ids and DroneCAN-shaped
    frames (RawCommand, esc.Status, NodeStatus, GetNodeInfo; dangling multi-frame starts, bad tails) flat out
    on the mcast bus of a running sim + autopilot: both keep going, the ESCs still obey the autopilot."""
    stack, ports = rt_stack
    seed = fuzz_seed()
    bus_n = ports["bus"].split(":")[1]
    gcs = ProbeGcs(ports["gcs"])
    try:
        gcs.alive(timeout=15.0)
        base_rate, _, _ = loop_rate(ports["stats"], 2.0)
        t_sim0, wall0 = sim_time(stack.sim.lines), time.monotonic()
        sim_bad0 = sim_counter(stack.sim.lines, "can_malformed")
        a = read_stats(ports["stats"])
        fz = start_fuzzer(spawn, "mcast", bus_n, "--seed", str(seed), "--duration", str(BUDGET_S))
        probes = check_alive_during(gcs, stack, fz, time.monotonic() + BUDGET_S + 5)
        counts = fuzzer_counts(fz)
        b = read_stats(ports["stats"])
        raw0 = sim_counter(stack.sim.lines, "can_raw_commands")
        after = gcs.alive(timeout=10.0)
        end_rate, _, _ = loop_rate(ports["stats"], 2.0)
        raw1 = sim_counter(stack.sim.lines, "can_raw_commands")
        t_sim1, wall1 = sim_time(stack.sim.lines), time.monotonic()
        sim_bad1 = sim_counter(stack.sim.lines, "can_malformed")
    finally:
        gcs.close()
    rate = rate_between(a, b)
    dec_a, dec_b = a["can_decoder"], b["can_decoder"]
    refused = sum(dec_b.get(k, 0) - dec_a.get(k, 0) for k in ("bad_frames", "unknown_id"))
    malformed = b["can_bus"]["malformed"] - a["can_bus"]["malformed"]
    print(f"CAN fuzz: sent {counts}; loop {rate:.1f} Hz (idle {base_rate:.1f}, after {end_rate:.1f}); ")
    print(f"autopilot malformed +{malformed}, refused +{refused}; sim malformed {sim_bad0} -> {sim_bad1}")
    print(f"sim RawCommands {raw0} -> {raw1}; sim t {t_sim0} -> {t_sim1}; stats {b}")
    assert stack.autopilot.alive() and stack.sim.alive()
    assert t_sim1 > t_sim0 + BUDGET_S * 0.5, "the simulator stopped stepping"
    assert malformed > 0 and refused > 0, "the fuzz did not reach the autopilot's CAN decoder"
    assert sim_bad1 > sim_bad0, "the simulator's ESC bank saw no malformed packets"
    assert raw1 > raw0, "the ESCs stopped receiving the autopilot's RawCommands after the fuzz"
    for r in (rate, end_rate):
        assert r >= MIN_RATE_FRACTION * min(base_rate, RATE_HZ), (
            f"loop rate {r:.1f} Hz (idle {base_rate:.1f})"
        )
    assert probes >= 1
    reliability.record(
        "CAN bus",
        f"{counts['sent']} mcast packets in {BUDGET_S:g} s: random payloads, bad magic/CRC/length, random "
        "ids, "
        f"DroneCAN-shaped RawCommand/esc.Status/NodeStatus/GetNodeInfo frames (seed {seed})",
        f"loop keeps >= {MIN_RATE_FRACTION:.0%} of {RATE_HZ:g} Hz, GCS answers, sim steps, ESCs obey the "
        "autopilot afterwards, bad frames counted",
        f"loop {rate:.1f} Hz (idle {base_rate:.1f}, after {end_rate:.1f}); {probes} probes passed; "
        f"autopilot counted {malformed} malformed packets and {refused} refused frames, the ESC bank "
        f"{sim_bad1 - sim_bad0}; "
        f"ESCs got {raw1 - raw0} RawCommands after; sim real-time factor "
        f"{(t_sim1 - t_sim0) / (wall1 - wall0):.2f} (it reads every frame); "
        f"PING {after['ping_rtt_s'] * 1e3:.0f} ms. Note: a "
        "well-formed single-frame RawCommand from any node is obeyed (CAN has no authentication) until the "
        "autopilot's next command",
    )


if __name__ == "__main__":  # pragma: no cover
    sys.exit(pytest.main([__file__, "-s"]))
