"""The planning process itself: one process, one job at a time, spoken to over a pipe.

What the robot's planner needs of a process pool — a job handed over, its result collected
without waiting, a process that died found and said — without a pool's queues, whose named
semaphores outlive a robot process killed outright (multiprocessing's resource tracker then
reports them as leaked, and unlinks them). A pipe is two descriptors: a kill leaves nothing
behind. The process is a fresh interpreter (spawn), never a fork of a process with threads.
"""

from __future__ import annotations

import multiprocessing
import signal
from collections.abc import Callable
from multiprocessing.connection import Connection
from typing import Any

from maggie_hw.errors import MaggieError


class WorkerDied(MaggieError):
    """The planning process is gone (killed, out of memory): its job will never be done."""


def _serve(conn: Connection, initializer: Callable[..., None], initargs: tuple[Any, ...]) -> None:
    """In the planning process: set up, then do each job handed over, in turn, until the
    robot's end of the pipe closes (a robot killed outright: its answer goes nowhere). A
    Ctrl-C at the robot's terminal is the robot's to act on: the robot ends this process."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    initializer(*initargs)
    while True:
        try:
            fn, args = conn.recv()
        except (EOFError, OSError):
            return
        try:
            answer: tuple[str, Any] = ("ok", fn(*args))
        except Exception as exc:  # noqa: BLE001 -- the job's own error, handed back to the robot
            answer = ("error", exc)
        try:
            conn.send(answer)
        except OSError:
            return


class Job:
    """A job handed to the planning process: ``done`` never waits; ``result`` is its value, or
    raises its error (WorkerDied for a process that died first)."""

    def __init__(self, worker: Worker) -> None:
        self._worker = worker
        self._answer: tuple[str, Any] | None = None

    def done(self) -> bool:
        if self._answer is None:
            self._answer = self._worker.answer()
        return self._answer is not None

    def result(self) -> Any:
        if not self.done():
            raise RuntimeError("the job is not done")
        assert self._answer is not None
        tag, value = self._answer
        if tag != "ok":
            raise value
        return value


class Worker:
    """One planning process, started at once."""

    def __init__(self, initializer: Callable[..., None], initargs: tuple[Any, ...]) -> None:
        ctx = multiprocessing.get_context("spawn")
        self._conn, child = ctx.Pipe()
        self.process = ctx.Process(target=_serve, args=(child, initializer, initargs),
                                   name="maggie-planning", daemon=True)
        self.process.start()
        child.close()
        self._busy = False

    def submit(self, fn: Callable[..., Any], *args: Any) -> Job:
        """Hand ``fn(*args)`` over (one job at a time); WorkerDied if the process is gone."""
        if self._busy:
            raise RuntimeError("the planning process is still busy with a job")
        try:
            self._conn.send((fn, args))
        except (OSError, EOFError) as exc:
            raise WorkerDied(self._death(exc)) from None
        self._busy = True
        return Job(self)

    def answer(self) -> tuple[str, Any] | None:
        """The job's answer if it has come (never waits); a death, as a WorkerDied answer."""
        try:
            if not self._conn.poll():
                return None
            answer: tuple[str, Any] = self._conn.recv()
        except (OSError, EOFError) as exc:
            answer = ("error", WorkerDied(self._death(exc)))
        self._busy = False
        return answer

    def _death(self, exc: BaseException) -> str:
        self.process.join(timeout=1)
        code = self.process.exitcode
        how = "still running" if code is None else f"signal {-code}" if code < 0 else f"exit status {code}"
        return f"the planning process ended ({how}; {type(exc).__name__})"

    def close(self) -> None:
        """End the process now (a job half done is dropped), and the pipe."""
        self.process.terminate()
        self.process.join(timeout=5)
        self._conn.close()
