"""Running maggied as a real process in tests: start, read its lines, stop."""

from __future__ import annotations

import os
import queue
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path


def write_config(directory: Path, **overrides) -> Path:
    values = {"hardware": '"sim"', "time_scale": "2000", "state_dir": '"state"',
              "socket": '"ctl.sock"', "snapshot_every": "7", "seed": "5"}
    values.update({k: v for k, v in overrides.items()})
    lines = ["[maggied]"] + [f"{k} = {v}" for k, v in values.items()]
    path = directory / "maggied.toml"
    path.write_text("\n".join(lines) + "\n")
    return path


class Daemon:
    def __init__(self, config: Path, *extra: str, env: dict | None = None) -> None:
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "maggie_hw.service.daemon", "--config", str(config), *extra],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
            env={**os.environ, **(env or {})})
        self.lines: queue.SimpleQueue[str] = queue.SimpleQueue()
        self.seen: list[str] = []
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        for line in self.proc.stdout:
            self.lines.put(line.rstrip("\n"))

    def wait_for(self, prefix: str, timeout: float = 120.0) -> str:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            try:
                line = self.lines.get(timeout=0.1)
            except queue.Empty:
                if self.proc.poll() is not None and self.lines.empty():
                    break
                continue
            self.seen.append(line)
            if line.startswith(prefix):
                return line
        raise AssertionError(f"no line starting {prefix!r}; saw {self.seen[-5:]}; "
                             f"stderr: {self.stderr_now()}")

    def stderr_now(self) -> str:
        if self.proc.poll() is None:
            return "(still running)"
        return self.proc.stderr.read()

    def drain(self) -> list[str]:
        while True:
            try:
                self.seen.append(self.lines.get(timeout=0.2))
            except queue.Empty:
                if self.proc.poll() is not None:
                    try:
                        while True:
                            self.seen.append(self.lines.get_nowait())
                    except queue.Empty:
                        return self.seen

    def kill(self) -> None:
        self.proc.send_signal(signal.SIGKILL)
        self.proc.wait(timeout=10)

    def terminate(self) -> int:
        self.proc.send_signal(signal.SIGTERM)
        return self.proc.wait(timeout=20)


def run_to_end(config: Path, *extra: str, timeout: float = 300) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "maggie_hw.service.daemon", "--config",
                           str(config), *extra], capture_output=True, text=True, timeout=timeout)


def durable_indices(lines: list[str]) -> list[int]:
    return [int(x.split()[1]) for x in lines if x.startswith("durable ")]
