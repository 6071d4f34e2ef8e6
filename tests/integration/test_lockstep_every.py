"""vehicle-sim --lockstep-every N: one wait per N IMU steps, still deterministic, and it works with the
real autopilot process (whose control grid must fall on the waited steps)."""

from __future__ import annotations

import json
import socket

import numpy as np
import pytest

from bridge.mavlink import hil_contract as ls
from hil.run.stack import Stack, StackConfig
from tests.integration.test_hil_link import Client, answer_hil_sensors, start_sim
from vehicle_sim.records.truth_log import load_truth_log

pytestmark = pytest.mark.integration

EVERY = 5
PERIOD_US = 4000


def sparse_client(port: int, steps: int) -> tuple[list[int], int]:
    """Answer only HIL_SENSORs on the waited grid (k % EVERY == 0) with controls f(t); return the sensor
    times seen and how many HIL_SENSORs were sent to us before we answered (per answer, at most EVERY)."""
    answered = 0

    def answer(cli: Client, t: int) -> None:
        nonlocal answered
        k = t // PERIOD_US
        if k % EVERY == 0:
            c = [0.4 * np.sin(0.02 * k), 0.0, 0.0, 0.0, 0.5, 0.5, -0.3, -0.3]
            cli.controls(c, t=t, flags=ls.LOCKSTEP)
            answered += 1

    times = answer_hil_sensors(port, steps, answer)
    return times, answered


def _port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_lockstep_every_n_is_deterministic_and_waits_once_per_n_steps(spawn, tmp_path):
    logs = []
    for run in range(2):
        port = _port()
        log = tmp_path / f"truth{run}.npz"
        stats = tmp_path / f"stats{run}.json"
        p = start_sim(
            spawn, port, "--lockstep", "--lockstep-every", str(EVERY), "--seed", "3",
            "--duration", "0.6", "--truth-log", str(log), "--stats-file", str(stats),
        )  # fmt: skip
        # the first lockstep period (EVERY ticks) is not sent: HIL_SENSORs from tick EVERY on
        times, answered = sparse_client(port, 150 - EVERY)
        assert p.proc.wait(15) == 0, p.output()
        assert answered == 150 // EVERY - 1
        assert times[: 150 - EVERY] == list(range(EVERY * PERIOD_US, 150 * PERIOD_US, PERIOD_US))  # in order
        st = json.loads(stats.read_text())
        assert st["lockstep_answers"] == 150 // EVERY - 1 and st["lockstep_misses"] == 0
        assert st["lockstep_every"] == EVERY and st["steps"] == 150
        logs.append(load_truth_log(log))
    a, b = logs
    for k in ("t", "eta", "nu", "thruster_forces"):
        np.testing.assert_array_equal(a[k], b[k])
    assert np.abs(a["eta"][-1, 2] - a["eta"][0, 2]) > 1e-4  # the controls did something


def test_the_sim_does_not_run_past_a_waited_step_without_its_answer(spawn, free_tcp_port):
    start_sim(spawn, free_tcp_port, "--lockstep", "--lockstep-every", str(EVERY))
    cli = Client(free_tcp_port)
    seen = [m.time_usec for m in cli.collect(0.8) if m.get_type() == "HIL_SENSOR"]
    # the first lockstep period is not sent; step 5 (the first HIL_SENSOR, t = 20 ms) is waited
    assert seen and set(seen) == {EVERY * PERIOD_US}
    cli.controls([0.0] * 8, t=EVERY * PERIOD_US, flags=ls.LOCKSTEP)
    seen = [m.time_usec for m in cli.collect(0.8) if m.get_type() == "HIL_SENSOR"]
    # steps 6..10 come without waiting; step 10 (t = 40 ms) is waited again
    assert sorted(set(seen)) == [k * PERIOD_US for k in range(EVERY + 1, 2 * EVERY + 1)]
    cli.close()


@pytest.mark.can
def test_real_autopilot_with_lockstep_every_has_no_misses(tmp_path, free_tcp_port, free_udp_ports, mcast_bus):
    stats = tmp_path / "sim.json"
    cfg = StackConfig(
        hil_port=free_tcp_port,
        gcs_ports=[free_udp_ports(1)[0]],
        bus=mcast_bus,
        lockstep=True,
        param_file=str(tmp_path / "params.json"),
        sim_args=["--lockstep-every", str(EVERY), "--duration", "3", "--stats-file", str(stats)],
    )
    st = Stack(cfg)
    try:
        st.start()
        assert st.sim.proc.wait(60) == 0, st.sim.output()[-2000:]
    finally:
        st.stop()
    s = json.loads(stats.read_text())
    assert s["sim_s"] == pytest.approx(3.0)
    assert s["lockstep_answers"] == round(3.0 / 0.004 / EVERY) - 1  # the first period is not sent
    assert s["lockstep_misses"] == 0 and s["unaligned_answers"] == 0 and s["can_wait_misses"] == 0


@pytest.mark.parametrize(
    "args, words",
    [
        (["--lockstep-every", "0"], ["--lockstep-every", ">= 1"]),
        (["--lockstep-every", "2.5"], ["--lockstep-every", "whole number"]),
        (["--esc-status-rate", "5"], ["--esc-status-rate", "10..1000"]),
    ],
)
def test_new_options_refuse_bad_values_in_one_line(spawn, free_tcp_port, args, words):
    from tests.integration.test_sim_cli import assert_one_line_error, run_to_exit

    rc, out = run_to_exit(spawn, "--hil", f"tcp:{free_tcp_port}", "--bus", "none", *args)
    assert_one_line_error(rc, out, *words)
