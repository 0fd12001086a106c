"""Running maggied as a real process in tests: start, read its lines, stop."""

from __future__ import annotations

import json
import os
import queue
import signal
import subprocess
import sys
import threading
import time
import zlib
from pathlib import Path


def resumed_at(first_line: str) -> int:
    """The update a start line says the service resumed at (0 for a new state)."""
    if "a new state" in first_line:
        return 0
    return int(first_line.split("resumed at update ")[1].split()[0])


def write_config(directory: Path, **overrides) -> Path:
    values = {"hardware": '"sim"', "time_scale": "2000", "state_dir": '"state"',
              "socket": '"ctl.sock"', "snapshot_every": "7", "seed": "5"}
    values.update({k: v for k, v in overrides.items()})
    lines = ["[maggied]"] + [f"{k} = {v}" for k, v in values.items()]
    path = directory / "maggied.toml"
    path.write_text("\n".join(lines) + "\n")
    return path


class Daemon:
    """A ``maggied`` of ``config`` as a process of its own, its stdout read line by line: the
    one way the tests and the benches start one and wait for it (``wait_ready``). ``stderr``:
    a file for a long run (a pipe nobody reads would fill and stop the service)."""

    def __init__(self, config: Path, *extra: str, env: dict | None = None, preexec_fn=None,
                 stderr=subprocess.PIPE) -> None:
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "maggie_hw.service.maggied", "--config", str(config), *extra],
            stdout=subprocess.PIPE, stderr=stderr, text=True,
            env={**os.environ, **(env or {})}, preexec_fn=preexec_fn)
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

    def wait_for_each(self, *prefixes: str, timeout: float = 120.0) -> dict[str, str]:
        """A line starting with each of ``prefixes``, in whatever order they come (the robot
        says "ready" and the doors process where its doors listen, each on its own time)."""
        found: dict[str, str] = {}
        end = time.monotonic() + timeout
        while len(found) < len(prefixes):
            line = self.wait_for("", timeout=max(0.1, end - time.monotonic()))
            for prefix in prefixes:
                if prefix not in found and line.startswith(prefix):
                    found[prefix] = line
        return found

    def wait_ready(self, *doors: str, timeout: float = 120.0) -> dict[str, str]:
        """Once the robot says it is ready and each of ``doors`` ("dashboard", "metrics",
        "foxglove") where it listens: each door's address."""
        found = self.wait_for_each("maggied: ready", *(f"maggied: {door} at" for door in doors),
                                   timeout=timeout)
        return {door: found[f"maggied: {door} at"].split()[3] for door in doors}

    def stderr_now(self) -> str:
        if self.proc.poll() is None:
            return "(still running)"
        return self.proc.stderr.read() if self.proc.stderr is not None else "(to a file)"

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
    return subprocess.run([sys.executable, "-m", "maggie_hw.service.maggied", "--config",
                           str(config), *extra], capture_output=True, text=True, timeout=timeout)


def durable_indices(lines: list[str]) -> list[int]:
    return [int(x.split()[1]) for x in lines if x.startswith("durable ")]


def http_call(host: str, port: int, method: str, path: str, headers=None, body=None):
    """One HTTP request on a connection of its own: (status, headers, body text)."""
    import http.client
    conn = http.client.HTTPConnection(host, port, timeout=30)
    try:
        conn.request(method, path, body=body, headers=headers or {})
        r = conn.getresponse()
        return r.status, dict(r.getheaders()), r.read().decode()
    finally:
        conn.close()


def wait_until(predicate, timeout=60.0):
    """Poll ``predicate`` until it holds; the timeout is a ceiling for a stuck service, far
    above what any machine needs, never a window the test depends on."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if predicate():
            return True
        time.sleep(0.05)
    return False


def journal_entries(path: Path) -> list[dict]:
    """Every update of a journal, each line's CRC checked, every line complete."""
    lines = path.read_bytes().split(b"\n")
    assert lines[-1] == b""                                  # every line complete
    out = []
    for raw in lines[1:-1]:
        crc, body = raw.decode().split(" ", 1)
        assert int(crc, 16) == zlib.crc32(body.encode())
        out.append(json.loads(body))
    return out


def durable_updates(journal: Path) -> int:
    """The updates a journal's live segment ends at (its first update, as its header says,
    and the updates in it)."""
    header = json.loads(journal.read_bytes().split(b"\n")[0].decode().split(" ", 1)[1])
    first = header["progress"]["updates"] if header.get("segment") else 0
    return first + sum(e.get("kind") not in ("load", "plan") for e in journal_entries(journal))


def check_replay(scenario, state_dir: Path) -> list[dict]:
    """The journal's updates are N, N+1, N+2 ... over every segment still kept (N = 0 when the
    first is there), each segment's header naming the bytes of the one before and its base;
    replayed from the oldest kept segment's base (the initial tables for the first) — and, at
    each load the journal records, from the tables it kept — they give the logged values bit
    for bit and the snapshot's tables; every update has exactly one row in the decision logs
    still kept (all of them where none was removed). Returns the update entries."""
    import hashlib

    import numpy as np

    from maggie_hw.decision.layout import ActionLayout
    from maggie_hw.decision.learning import oql_update
    from maggie_hw.decision.qtables import ObjectQTables, load_tables
    from maggie_hw.service.readers.log_set import LogSet
    from maggie_hw.service.state.segments import journal_set

    kept = journal_set(state_dir)
    replay = ObjectQTables(ActionLayout(scenario), scenario.personality.initial_q)
    first = json.loads(kept[0].read_bytes().split(b"\n")[0].decode().split(" ", 1)[1])
    start = 0
    if first.get("segment"):
        base = state_dir / first["base"]["file"]
        assert hashlib.sha256(base.read_bytes()).hexdigest() == first["base"]["sha256"]
        load_tables(replay, base)
        start = first["progress"]["updates"]
    lines: list[dict] = []
    for before, segment in zip([None, *kept], kept):
        header = json.loads(segment.read_bytes().split(b"\n")[0].decode().split(" ", 1)[1])
        if before is not None:
            assert header["follows_sha256"] == hashlib.sha256(before.read_bytes()).hexdigest()
            assert header["progress"]["updates"] == start + sum(e.get("kind") != "load" for e in lines)
        lines += journal_entries(segment)
    entries = [e for e in lines if e.get("kind") != "load"]
    assert [e["index"] for e in entries] == list(range(start, start + len(entries)))
    for e in lines:
        if e.get("kind") == "load":
            table = state_dir / e["file"]
            assert hashlib.sha256(table.read_bytes()).hexdigest() == e["sha256"]
            load_tables(replay, table, numbers_may_differ=True)
            continue
        before, after = oql_update(replay, e["action"], e["inner"], tuple(e["states"]), e["reward"],
                                   e["inner_next"], tuple(e["states_next"]), e["alpha"],
                                   scenario.personality.gamma)
        assert (before, after) == (e["q_before"], e["q_after"])
    saved = ObjectQTables(ActionLayout(scenario), 1.0)
    header = load_tables(saved, state_dir / "qtables.npz")
    live = journal_entries(state_dir / "journal.jsonl")
    if header.get("journal_lines", header["updates"]) == len(live):
        assert all(np.array_equal(a, b) for a, b in zip(replay.tables, saved.tables))
    with LogSet([state_dir], say=False) as log:
        indices = [r["update_index"] for r in log.rows() if r["update_index"] is not None]
    if indices and indices[0] <= start:
        assert sorted(i for i in indices if i >= start) == list(range(start, start + len(entries)))
    else:                    # the oldest rows were removed: every update after them has its row
        assert sorted(indices) == list(range(indices[0] if indices else 0, start + len(entries)))
    return entries


def children_of(pid: int) -> list[int]:
    """The processes ``pid`` started (Linux)."""
    return [int(p) for p in Path(f"/proc/{pid}/task/{pid}/children").read_text().split()]


def running(pid: int) -> bool:
    """Alive, and not a zombie nobody has reaped yet."""
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (FileNotFoundError, ProcessLookupError):
        return False
    return state != "Z"
