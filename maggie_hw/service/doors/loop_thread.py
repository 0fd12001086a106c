"""A door's event loop on a thread of its own: begun with what the door does first (listen),
ended with what it does last, and a door that cannot listen is one clear error for its
caller, who says why and goes on without it.
"""

from __future__ import annotations

import asyncio
import contextlib
import threading
from collections.abc import Awaitable, Callable
from typing import Any

from maggie_hw.errors import MaggieError

Step = Callable[[], Awaitable[None]]


class LoopThread:
    """One event loop and the thread that runs it (``start``, ``stop``, ``call_soon``)."""

    def __init__(self, name: str) -> None:
        self.name = name
        self.loop: asyncio.AbstractEventLoop | None = None
        self._thread: threading.Thread | None = None

    def start(self, begin: Step, end: Step, where: str) -> None:
        """Run ``begin`` on a new loop in a new thread and return once it has: MaggieError
        ("WHERE: cannot listen there: why") if it failed; the loop then runs until ``stop``,
        and ``end`` last."""
        started = threading.Event()
        failure: list[BaseException] = []

        def serve() -> None:
            loop = self.loop = asyncio.new_event_loop()
            try:
                loop.run_until_complete(begin())
            except BaseException as exc:            # reported to the caller, who says why
                failure.append(exc)
                started.set()
                loop.close()
                return
            started.set()
            loop.run_forever()
            with contextlib.suppress(Exception):
                loop.run_until_complete(end())
            loop.close()

        self._thread = threading.Thread(target=serve, name=self.name, daemon=True)
        self._thread.start()
        started.wait()
        if failure:
            exc = failure[0]
            why = exc.strerror if isinstance(exc, OSError) and exc.strerror else str(exc)
            raise MaggieError(f"{where}: cannot listen there: {why}") from None

    def stop(self) -> None:
        if self.loop is not None and self._thread is not None and self._thread.is_alive():
            self.loop.call_soon_threadsafe(self.loop.stop)
            self._thread.join(timeout=10)

    def call_soon(self, callback: Any, *args: Any) -> None:
        """Run ``callback`` on the loop, from any thread (nothing if it is not running)."""
        loop = self.loop
        if loop is not None and loop.is_running():
            with contextlib.suppress(RuntimeError):          # closed meanwhile
                loop.call_soon_threadsafe(callback, *args)
