"""Where a sweep's runs execute: in this process, in local worker processes, or as Ray tasks.

Every backend runs the same function, :func:`run_task`, on the same :class:`RunTask` (a run
depends on its inputs alone: its seed gives it its own random streams), so the rows do not
depend on the backend or on the number of workers. Each yields runs as they finish, never
holding more than a few per worker in flight: a sweep of a million runs does not queue a
million futures, and what finished is written at once.
"""

from __future__ import annotations

import logging
import os
import signal
import socket
import time
from collections.abc import Iterable, Iterator
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from types import TracebackType
from typing import Any

from maggie_hw.errors import ConfigError
from maggie_hw.planning.background import end_with_parent
from maggie_hw.runs.many import simulate
from maggie_hw.scenario.loader import parse_scenario
from maggie_hw.sweep.spec import RunTask

Outcome = dict[str, dict[str, float]]          # phase -> its figures, the run's wall time included
IN_FLIGHT_PER_WORKER = 4


def run_task(task: RunTask) -> Outcome:
    """One run of the protocol on the fast simulator (in a worker: only figures travel back)."""
    start = time.perf_counter()
    overrides = task.overrides or None
    world = parse_scenario(task.world.text, task.world.source, overrides=overrides)
    prior = None if task.prior is None else parse_scenario(task.prior.text, task.prior.source,
                                                           overrides=overrides)
    result = simulate(world, task.policy, task.seed, hours=task.hours, prior=prior)
    wall = time.perf_counter() - start
    return {phase: {**m.as_dict(), "hours": task.hours[phase], "wall_s": wall}
            for phase, m in result.phases.items()}


class Backend:
    """Runs tasks, yielding ``(task, outcome)`` as each finishes. A context manager."""

    name = "serial"
    workers = 1

    def map_unordered(self, tasks: Iterable[RunTask]) -> Iterator[tuple[RunTask, Outcome]]:
        for task in tasks:
            yield task, run_task(task)

    def __enter__(self) -> Backend:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()

    def close(self) -> None:
        pass


class _InFlight(Backend):
    """Keeps a few runs per worker in flight and yields each as it finishes; a subclass says
    how to submit a run, which of those submitted have finished, and how to get or drop one."""

    def map_unordered(self, tasks: Iterable[RunTask]) -> Iterator[tuple[RunTask, Outcome]]:
        todo = iter(tasks)
        running: dict[Any, RunTask] = {}
        try:
            while True:
                while len(running) < IN_FLIGHT_PER_WORKER * self.workers:
                    task = next(todo, None)
                    if task is None:
                        break
                    running[self._submit(task)] = task
                if not running:
                    return
                for handle in self._finished(list(running)):
                    yield running.pop(handle), self._result(handle)
        finally:
            for handle in running:
                self._cancel(handle)

    def _submit(self, task: RunTask) -> Any:
        raise NotImplementedError

    def _finished(self, handles: list[Any]) -> list[Any]:
        raise NotImplementedError

    def _result(self, handle: Any) -> Outcome:
        raise NotImplementedError

    def _cancel(self, handle: Any) -> None:
        raise NotImplementedError


def _worker_start(parent: int) -> None:
    """A worker leaves Ctrl-C to the sweep, which stops handing out runs and keeps what finished,
    and ends when the sweep (``parent``) is killed outright."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    end_with_parent(parent)


class LocalBackend(_InFlight):
    """``jobs`` worker processes on this machine (one is this process itself: no pool)."""

    name = "local"

    def __init__(self, jobs: int) -> None:
        self.workers = jobs
        self._pool = ProcessPoolExecutor(max_workers=jobs, initializer=_worker_start,
                                         initargs=(os.getpid(),)) if jobs > 1 else None

    def map_unordered(self, tasks: Iterable[RunTask]) -> Iterator[tuple[RunTask, Outcome]]:
        if self._pool is None:
            return Backend.map_unordered(self, tasks)
        return super().map_unordered(tasks)

    def _submit(self, task: RunTask) -> Future[Outcome]:
        assert self._pool is not None
        return self._pool.submit(run_task, task)

    def _finished(self, handles: list[Any]) -> list[Any]:
        done, _ = wait(handles, return_when=FIRST_COMPLETED)
        return sorted(done, key=handles.index)

    def _result(self, handle: Any) -> Outcome:
        return handle.result()

    def _cancel(self, handle: Any) -> None:
        handle.cancel()

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None


# HTTP/2's client preface and an empty SETTINGS frame: a gRPC server (Ray's GCS, its client
# server) answers with a SETTINGS frame of its own (RFC 9113, 3.4 and 6.5)
HTTP2_PREFACE = b"PRI * HTTP/2.0\r\n\r\nSM\r\n\r\n" + bytes([0, 0, 0, 4, 0, 0, 0, 0, 0])
SETTINGS_FRAME = 4


def reachable(address: str, timeout_s: float = 5.0) -> None:
    """Fail in one line, within ``timeout_s``, when no Ray cluster answers at ``address``:
    nothing listens (Ray itself keeps retrying a dead address for minutes), or something
    listens that does not speak gRPC (Ray would hang there, printing its C++ warnings)."""
    target = address.removeprefix("ray://")
    host, _, port = target.rpartition(":")
    if not host or not port.isdigit():
        raise ConfigError(f"--ray {address}: expected auto, local, HOST:PORT or ray://HOST:PORT")
    try:
        with socket.create_connection((host.strip("[]"), int(port)), timeout=timeout_s) as s:
            s.sendall(HTTP2_PREFACE)
            answer = b""
            while len(answer) < 9:                      # a frame's header
                chunk = s.recv(9 - len(answer))
                if not chunk:
                    break
                answer += chunk
    except TimeoutError:
        raise ConfigError(f"--ray {address}: something listens there but does not answer as a Ray "
                          f"cluster does (no gRPC reply within {timeout_s:g} s)") from None
    except OSError as exc:
        raise ConfigError(f"--ray {address}: cannot reach a Ray cluster there: "
                          f"{exc.strerror or exc}") from None
    if len(answer) < 9 or answer[3] != SETTINGS_FRAME:
        raise ConfigError(f"--ray {address}: something listens there but it is not a Ray cluster "
                          "(it does not speak gRPC)")


class RayBackend(_InFlight):
    """Ray tasks on a cluster: ``address`` is ``auto`` (the cluster this machine knows of, else a
    new local instance), ``local`` (always a new local instance) or a cluster's address. Every
    node needs maggie-hw installed (the tasks import it)."""

    name = "ray"

    def __init__(self, address: str, num_cpus: int | None = None) -> None:
        try:
            import ray
        except ImportError:
            raise ConfigError("--ray needs Ray, an optional extra: pip install 'maggie-hw[ray]'") from None
        self._ray = ray
        self._started = not ray.is_initialized()
        if self._started and address not in ("auto", "local"):
            reachable(address)
        if self._started:
            options: dict[str, Any] = {"include_dashboard": False, "log_to_driver": False,
                                       "logging_level": logging.WARNING}
            if address == "local" or num_cpus is not None:
                options["num_cpus"] = num_cpus
            try:
                ray.init(address=None if address == "auto" else address, **options)
            except (ConnectionError, ValueError, RuntimeError) as exc:
                raise ConfigError(f"--ray {address}: cannot reach a Ray cluster: {exc}") from None
        self.workers = max(1, int(ray.cluster_resources().get("CPU", 1)))
        self._remote = ray.remote(run_task)

    def _submit(self, task: RunTask) -> Any:
        return self._remote.remote(task)

    def _finished(self, handles: list[Any]) -> list[Any]:
        return list(self._ray.wait(handles, num_returns=1)[0])

    def _result(self, handle: Any) -> Outcome:
        return self._ray.get(handle)

    def _cancel(self, handle: Any) -> None:
        self._ray.cancel(handle)

    def close(self) -> None:
        if self._started and self._ray.is_initialized():
            self._ray.shutdown()
            self._started = False
