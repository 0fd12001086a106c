"""The operator's doors under a crowd: half requests on the dashboard and idle control clients.

    python bench/doors.py [--half 1500] [--sources 30] [--idle 200] [--seconds 30] [--nofile 4096]

One time-scaled ``maggied`` (the dashboard on, at the unit's ``LimitNOFILE``) lives a quiet
window, then a crowded one of the same length: ``--half`` TCP connections to the dashboard
from ``--sources`` loopback addresses (one address is held to 64 by itself), each sending
half a request and nothing more, reconnected when the service cuts them off; and
``--idle`` control-socket clients that never say anything (reconnected too). All
through both windows ``maggie console status`` is timed every 0.5 s. It prints the
console's times (median, p99, worst, failures) in each window, the decision loop's pace
in the crowd as a ratio to its pace in the quiet window of the same run, the descriptors
maggied held at the worst, and how many lines it wrote on stderr.

Wall times are this machine's; the pace is a ratio measured in the same run.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import resource
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

from maggie_hw.service.control import request

ROOT = Path(__file__).resolve().parent.parent


def percentile(xs: list[float], q: float) -> float:
    xs = sorted(xs)
    return xs[min(len(xs) - 1, int(q * len(xs)))] if xs else float("nan")


class Crowd:
    """Keeps ``half`` half requests on the dashboard and ``idle`` silent control clients open."""

    def __init__(self, host: str, port: int, sock: Path, half: int, idle: int, sources: int) -> None:
        self.host, self.port, self.sock, self.half, self.idle = host, port, sock, half, idle
        self.sources = sources
        self.stop = threading.Event()
        self.reconnects = 0

    def _open_half(self, n: int) -> socket.socket | None:
        with contextlib.suppress(OSError):
            source = f"127.0.{1 + n % self.sources // 250}.{1 + n % self.sources % 250}"
            s = socket.create_connection((self.host, self.port), timeout=5, source_address=(source, 0))
            s.sendall(b"GET / HTTP/1.1\r\nHost: 127.0.0.1\r\n")
            s.setblocking(False)
            return s
        return None

    def _open_idle(self) -> socket.socket | None:
        s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        s.setblocking(False)
        if s.connect_ex(str(self.sock)) in (0, 115):        # connected or in progress
            return s
        s.close()
        return None

    def run(self) -> None:
        held: list[tuple[socket.socket, bool]] = []
        while not self.stop.is_set():
            alive = []
            for s, is_half in held:
                try:
                    closed = s.recv(1) == b""
                except BlockingIOError:
                    closed = False
                except OSError:
                    closed = True
                if closed:
                    s.close()
                    self.reconnects += 1
                else:
                    alive.append((s, is_half))
            held = alive
            halves = sum(1 for _, h in held if h)
            for n in range(self.half - halves):
                if (s := self._open_half(n)) is not None:
                    held.append((s, True))
            for _ in range(self.idle - (len(held) - halves)):
                if (s := self._open_idle()) is not None:
                    held.append((s, False))
            self.stop.wait(0.5)
        for s, _ in held:
            s.close()


def window(sock: Path, seconds: float, pid: int) -> dict:
    times, failures, fds = [], 0, 0
    first = request(sock, {"cmd": "status"}, timeout=30)["status"]
    t0 = time.monotonic()
    while time.monotonic() - t0 < seconds:
        start = time.monotonic()
        try:
            ok = request(sock, {"cmd": "status"}, timeout=5).get("ok")
        except Exception:                           # noqa: BLE001 -- a failure to count
            ok = False
        times.append(time.monotonic() - start)
        failures += not ok
        with contextlib.suppress(OSError):
            fds = max(fds, len(os.listdir(f"/proc/{pid}/fd")))
        time.sleep(max(0.0, 0.5 - (time.monotonic() - start)))
    last = request(sock, {"cmd": "status"}, timeout=30)["status"]
    span = time.monotonic() - t0
    return {"times": times, "failures": failures, "fds": fds,
            "pace": (last["robot_s"] - first["robot_s"]) / span}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--half", type=int, default=1500, help="half requests held on the dashboard")
    ap.add_argument("--idle", type=int, default=200, help="idle control clients held")
    ap.add_argument("--seconds", type=float, default=30.0, help="length of each window (wall s)")
    ap.add_argument("--nofile", type=int, default=4096, help="maggied's descriptor limit (the unit's)")
    ap.add_argument("--sources", type=int, default=30,
                    help="loopback addresses the half requests come from (127.0.x.y)")
    ap.add_argument("--time-scale", type=float, default=300.0)
    a = ap.parse_args()
    need = a.half + a.idle + 256
    soft, hard = resource.getrlimit(resource.RLIMIT_NOFILE)
    if soft < need:
        resource.setrlimit(resource.RLIMIT_NOFILE, (min(need, hard), hard))
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp)
        (d / "maggied.toml").write_text(
            f'[maggied]\nhardware = "sim"\ntime_scale = {a.time_scale}\nstate_dir = "state"\n'
            'socket = "ctl.sock"\n[maggied.dashboard]\naddress = "127.0.0.1:0"\n')
        err = open(d / "stderr", "w+")  # noqa: SIM115 -- read back after the process ends
        proc = subprocess.Popen([sys.executable, "-m", "maggie_hw.service.maggied", "--config",
                                 str(d / "maggied.toml")], stdout=subprocess.PIPE, stderr=err, text=True,
                                preexec_fn=lambda: resource.setrlimit(resource.RLIMIT_NOFILE,
                                                                      (a.nofile, a.nofile)))
        url = ""
        assert proc.stdout is not None
        for line in proc.stdout:
            if line.startswith("maggied: dashboard at"):
                url = line.split()[3]
            if line.startswith("maggied: ready"):
                break
        threading.Thread(target=lambda: [None for _ in proc.stdout], daemon=True).start()  # type: ignore[union-attr]
        host, port = url.removeprefix("http://").rstrip("/").rsplit(":", 1)
        sock = d / "ctl.sock"
        try:
            print(f"maggied at time scale {a.time_scale:g}, LimitNOFILE {a.nofile}: a quiet window "
                  f"of {a.seconds:g} s, then {a.half} half requests and {a.idle} idle control clients",
                  flush=True)
            quiet = window(sock, a.seconds, proc.pid)
            crowd = Crowd(host, int(port), sock, a.half, a.idle, a.sources)
            thread = threading.Thread(target=crowd.run, daemon=True)
            thread.start()
            time.sleep(3.0)                          # the crowd gathers
            crowded = window(sock, a.seconds, proc.pid)
            crowd.stop.set()
            thread.join()
        finally:
            proc.terminate()
            code = proc.wait(timeout=60)
        err.seek(0)
        lines = err.read().splitlines()
    for name, w in (("quiet", quiet), ("crowded", crowded)):
        t = w["times"]
        print(f"{name:8s} console status: {len(t)} calls, median {1000 * percentile(t, 0.5):.0f} ms, "
              f"p99 {1000 * percentile(t, 0.99):.0f} ms, worst {1000 * max(t):.0f} ms, "
              f"{w['failures']} failed; maggied held at most {w['fds']} descriptors")
    print(f"the decision loop's pace in the crowd: {crowded['pace'] / quiet['pace']:.2f} x the quiet one "
          f"({crowded['pace']:.0f} against {quiet['pace']:.0f} robot-s per wall second)")
    print(f"the crowd was cut off and came back {crowd.reconnects} times; maggied wrote {len(lines)} "
          f"lines on stderr, exit status {code}")
    for line in lines[:12]:
        print(f"  {line}")
    return 0 if code == 0 else 1


if __name__ == "__main__":
    raise SystemExit(main())
