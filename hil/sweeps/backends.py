"""Where the runs go: whole runs are the tasks (a run is 0.1-10 s of work; per-step tasks would drown in
the engines' per-task overhead), rows come back as runs finish, in any order.

- ``PoolBackend``: concurrent.futures' process pool over this machine's cores (spawned workers: a fresh
  interpreter each, no state forked from the coordinator), each warmed once by its initializer
  (hil.sweeps.runner.warm_up: numba's kernels loaded once per worker, not once per run), its numeric
  libraries single-threaded (ONE_THREAD).
- ``RayBackend``: the same tasks as Ray remote functions (num_cpus = 1 each). No address: a local Ray
  instance with `workers` CPUs; an address (`ray start --head` printed it): that cluster, every CPU of it.
  Each Ray worker process warms itself on its first task. The project must be importable on every node
  (an installed wheel, or PYTHONPATH set where `ray start` ran; ship_code = True sends the project's
  packages with the job as runtime_env py_modules instead).
- ``InlineBackend``: the runs one after another in this process (--workers 0; tests, replays).

At most 2 tasks per worker are in flight, so a stopped sweep leaves little work half done and the
coordinator's ledger is never far behind the workers.
"""

from __future__ import annotations

import multiprocessing
import os
from collections.abc import Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from pathlib import Path
from typing import Any

from hil.sweeps.runner import RunTask, execute, warm_up
from hil.sweeps.variant import Base

PROJECT_PACKAGES = ("hil", "vehicle_sim", "autopilot", "bridge", "vehicles", "common")
# one run per core: a worker's numeric libraries run single-threaded (as Ray sets OMP_NUM_THREADS=1 for its
# workers), else two workers' BLAS / numba thread pools fight over the same cores
ONE_THREAD = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS")
IN_FLIGHT_PER_WORKER = 2


def _execute_warm(task: RunTask) -> tuple[Any, dict[str, Any]]:
    warm_up(task.base)
    return task.tag, execute(task)


class InlineBackend:
    name = "inline"

    def __init__(self, workers: int = 1) -> None:
        self.workers = 1

    def run(self, tasks: Sequence[RunTask]) -> Iterator[tuple[Any, dict[str, Any]]]:
        for t in tasks:
            yield _execute_warm(t)

    def close(self) -> None:
        pass


class PoolBackend:
    name = "pool"

    def __init__(self, workers: int, base: Base | None = None) -> None:
        self.workers = max(1, int(workers))
        for var in ONE_THREAD:  # spawned workers inherit this environment (set before they start)
            os.environ.setdefault(var, "1")
        self._pool = ProcessPoolExecutor(
            self.workers,
            mp_context=multiprocessing.get_context("spawn"),
            initializer=warm_up if base is not None else None,
            initargs=(base,) if base is not None else (),
        )

    def run(self, tasks: Sequence[RunTask]) -> Iterator[tuple[Any, dict[str, Any]]]:
        todo = list(reversed(tasks))
        running = set()
        while todo or running:
            while todo and len(running) < self.workers * IN_FLIGHT_PER_WORKER:
                running.add(self._pool.submit(_execute_warm, todo.pop()))
            finished, running = wait(running, return_when=FIRST_COMPLETED)
            for f in finished:
                yield f.result()

    def close(self) -> None:
        self._pool.shutdown(wait=True, cancel_futures=True)


class RayBackend:
    name = "ray"

    def __init__(self, workers: int, address: str | None = None, ship_code: bool = False) -> None:
        import ray  # the optional extra `cluster`: imported only when this backend is asked for

        self._ray = ray
        env = {}
        if ship_code:  # the project's package folders, uploaded with the job
            root = Path(__file__).resolve().parents[2]
            env["py_modules"] = [str(root / p) for p in PROJECT_PACKAGES]
        kw: dict[str, Any] = {"include_dashboard": False, "log_to_driver": False}
        if env:
            kw["runtime_env"] = env
        if address:
            ray.init(address=address, **kw)
            self.workers = max(1, int(ray.cluster_resources().get("CPU", 1)))
        else:
            ray.init(num_cpus=max(1, int(workers)), **kw)
            self.workers = max(1, int(workers))
        self._remote = ray.remote(num_cpus=1, max_retries=0)(_execute_warm)

    def run(self, tasks: Sequence[RunTask]) -> Iterator[tuple[Any, dict[str, Any]]]:
        ray = self._ray
        todo = list(reversed(tasks))
        running: list = []
        while todo or running:
            while todo and len(running) < self.workers * IN_FLIGHT_PER_WORKER:
                running.append(self._remote.remote(todo.pop()))
            finished, running = ray.wait(running, num_returns=1)
            for ref in finished:
                yield ray.get(ref)

    def close(self) -> None:
        self._ray.shutdown()


def make_backend(name: str, workers: int, base: Base | None = None, address: str | None = None,
                 ship_code: bool = False):  # fmt: skip
    """The backend by name ("pool" or "ray"; workers 0 with the pool: inline in this process)."""
    if name == "ray" or address:
        return RayBackend(workers, address, ship_code)
    if workers <= 0:
        return InlineBackend()
    return PoolBackend(workers, base)
