"""`hil fault` against a real control port (served by this test in a thread), and the stack's control port
option (`hil up` picks a free one and prints it; the simulator gets --control-port)."""

from __future__ import annotations

import argparse
import json
import threading

import pytest

from hil.commands.fault import main as fault_main
from hil.commands.up import add_stack_options, config_from_args, endpoints_text
from hil.errors import UserError
from hil.run.stack import StackConfig
from hil.run.supervisor import StatusBoard
from vehicle_sim.faults.board import FaultBoard
from vehicle_sim.faults.control_port import ControlPort


@pytest.fixture
def served():
    """A ControlPort polled by a thread at sim time 7.5 s; yields (port, board)."""
    board, port, stop = FaultBoard(8), ControlPort(0), threading.Event()

    def serve():
        while not stop.is_set():
            port.poll(board, 7.5)
            stop.wait(0.005)

    th = threading.Thread(target=serve, daemon=True)
    th.start()
    yield port.port, board
    stop.set()
    th.join(5)
    port.close()


def test_hil_fault_sends_acks_and_exit_codes(served, capsys):
    port, board = served
    assert fault_main(["--port", str(port), "esc", "silent", "--index", "2", "--duration", "4"]) == 0
    ack = json.loads(capsys.readouterr().out)
    assert ack == {"ok": True, "t_s": 7.5, "active": ["esc2:silent"]}
    assert board.get("esc", 2).t_end_s == pytest.approx(11.5)
    assert fault_main(["--port", str(port), "pressure", "bias", "--magnitude", "-300"]) == 0
    assert board.get("pressure").spec.size == -300.0
    capsys.readouterr()
    assert fault_main(["--port", str(port), "imu", "melt"]) == 1  # refused: the ack says why
    assert "not a fault mode of imu" in json.loads(capsys.readouterr().out)["error"]
    assert fault_main(["--port", str(port), "status"]) == 0
    assert json.loads(capsys.readouterr().out)["active"] == ["esc2:silent", "pressure:bias"]
    assert fault_main(["--port", str(port), "all", "clear"]) == 0 and board.labels() == []


def test_hil_fault_without_a_simulator_is_one_line(free_udp_port):
    with pytest.raises(UserError, match=f"no answer.*--control-port {free_udp_port}"):
        fault_main(["--port", str(free_udp_port), "leak", "on"])


def test_stack_gets_a_free_control_port_and_prints_it(free_tcp_port):
    ap = argparse.ArgumentParser()
    add_stack_options(ap)
    cfg = config_from_args(ap.parse_args(["--hil-port", str(free_tcp_port)]))
    assert cfg.control_port is not None and 1 <= cfg.control_port <= 65535
    argv = cfg.sim_argv()
    assert argv[argv.index("--control-port") + 1] == str(cfg.control_port)
    assert f"faults     udp:127.0.0.1:{cfg.control_port}" in endpoints_text(cfg)
    assert "--control-port" not in StackConfig().sim_argv()  # off unless asked


def test_hil_up_status_line_shows_active_faults():
    b = StatusBoard()
    b.feed("status t=3.000s rtf=1.00 connected=yes src=can faults=none")
    assert "FAULTS" not in b.line()
    b.feed("status t=4.000s rtf=1.00 connected=yes src=can faults=esc1:silent,leak:on")
    assert b.line().endswith(" FAULTS=esc1:silent,leak:on")
