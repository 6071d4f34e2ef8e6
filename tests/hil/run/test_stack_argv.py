"""hil.run.stack's simulator command line: a lockstep stack runs our autopilot, which always answers, so the
simulator waits for its first answer however long a loaded machine takes to give it (the simulator's "auto"
start-up would free-run after FIRST_ANSWER_WAIT_S wall s and make the run depend on wall time)."""

from hil.run.stack import StackConfig


def _after(argv: list[str], flag: str) -> str:
    return argv[argv.index(flag) + 1]


def test_a_lockstep_stack_never_lets_the_simulator_free_run():
    argv = StackConfig(lockstep=True, lockstep_every=5).sim_argv()
    assert _after(argv, "--free-run") == "off"
    assert _after(argv, "--lockstep-every") == "5"


def test_a_real_time_stack_passes_no_start_up_mode():
    assert "--free-run" not in StackConfig(lockstep=False).sim_argv()
