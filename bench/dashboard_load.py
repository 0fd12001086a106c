"""What watching costs the robot: the decision loop's timing with 20 dashboard viewers.

    python bench/dashboard_load.py [--viewers 20] [--seconds 60] [--time-scale 100]

One time-scaled maggied (the emulated lab, oql) serves its dashboard. Three phases of
``--seconds`` each, in one run: no viewer, ``--viewers`` live pages (each a connection to
/api/stream reading every event, as a browser's EventSource does), no viewer again. For
each phase: how late fixed-length skills end, in wall milliseconds (the status's ``lag``:
the decision, the learning update and the frames' round trip — what a busier process would
stretch), taken as the mean of 5-second windows with its 95 % interval; the service's CPU
time per wall second (from /proc); the events the viewers got. Printed as ratios against
the two phases without viewers.
"""

from __future__ import annotations

import argparse
import http.client
import os
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent.parent / "tests"))

from maggie_hw.service.doors.control_client import request  # noqa: E402

from service_helpers import Daemon, write_config  # noqa: E402

WINDOW_S = 5.0


def cpu_s(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def lag(sock: Path) -> tuple[int, float]:
    """(skills, robot seconds late in all) so far."""
    rep = request(sock, {"cmd": "status"})["status"]["lag"]
    return rep["skills"], rep["robot_s"] * rep["skills"]


class Viewer(threading.Thread):
    def __init__(self, host: str, port: int, token: str, stop: threading.Event) -> None:
        super().__init__(daemon=True)
        self.host, self.port, self.token, self.stop_ = host, port, token, stop
        self.events = 0
        self.failed: str | None = None

    def run(self) -> None:
        try:
            conn = http.client.HTTPConnection(self.host, self.port, timeout=30)
            conn.request("GET", "/api/stream", headers={"Cookie": f"maggie_dashboard={self.token}"})
            r = conn.getresponse()
            if r.status != 200:
                self.failed = f"HTTP {r.status}"
                return
            while not self.stop_.is_set():
                line = r.fp.readline()
                if not line:
                    self.failed = "stream ended"
                    return
                self.events += line.startswith(b"data: ")
            conn.close()
        except OSError as exc:
            self.failed = str(exc)


def phase(sock: Path, pid: int, seconds: float, scale: float) -> dict:
    windows = []
    c0, t0 = cpu_s(pid), time.monotonic()
    skills, late = lag(sock)
    end = t0 + seconds
    while time.monotonic() < end:
        time.sleep(WINDOW_S)
        s2, l2 = lag(sock)
        if s2 > skills:
            windows.append(1e3 * (l2 - late) / (s2 - skills) / scale)
        skills, late = s2, l2
    cpu = (cpu_s(pid) - c0) / (time.monotonic() - t0)
    w = np.array(windows)
    half = 1.96 * w.std(ddof=1) / np.sqrt(len(w)) if len(w) > 1 else float("nan")
    return {"late_ms": float(w.mean()), "half": float(half), "cpu": cpu, "windows": len(w)}


def said(p: dict) -> str:
    return (f"skills end {p['late_ms']:.2f} ± {p['half']:.2f} ms late ({p['windows']} windows), "
            f"CPU {p['cpu']:.3f} s per s")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--viewers", type=int, default=20)
    ap.add_argument("--seconds", type=float, default=60.0, help="each phase, wall seconds")
    ap.add_argument("--time-scale", type=float, default=100.0)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp)
        config = write_config(d, time_scale=str(args.time_scale), snapshot_every="100")
        config.write_text(config.read_text() + '[maggied.dashboard]\naddress = "127.0.0.1:0"\n'
                          f"max_viewers = {args.viewers}\n")
        daemon = Daemon(config)
        try:
            daemon.wait_for("maggied: ready")
            sock = d / "ctl.sock"
            dash = request(sock, {"cmd": "dashboard"})["dashboard"]
            host, port = dash["url"].removeprefix("http://").rstrip("/").rsplit(":", 1)
            print(f"maggied at time scale {args.time_scale:g}, {args.seconds:g} s a phase", flush=True)
            quiet1 = phase(sock, daemon.proc.pid, args.seconds, args.time_scale)
            print(f"  no viewer:       {said(quiet1)}", flush=True)
            stop = threading.Event()
            viewers = [Viewer(host, int(port), dash["viewer"], stop) for _ in range(args.viewers)]
            for v in viewers:
                v.start()
            watched = phase(sock, daemon.proc.pid, args.seconds, args.time_scale)
            stop.set()
            for v in viewers:
                v.join(timeout=10)
            events = [v.events for v in viewers]
            failed = [v.failed for v in viewers if v.failed]
            print(f"  {args.viewers} viewers:      {said(watched)}; "
                  f"events per viewer {min(events)}..{max(events)}"
                  f"{'; FAILED ' + str(failed) if failed else ''}", flush=True)
            quiet2 = phase(sock, daemon.proc.pid, args.seconds, args.time_scale)
            print(f"  no viewer again: {said(quiet2)}", flush=True)
        finally:
            daemon.terminate()
    base_late = (quiet1["late_ms"] + quiet2["late_ms"]) / 2
    base_cpu = (quiet1["cpu"] + quiet2["cpu"]) / 2
    print(f"\nskills end late by {watched['late_ms']:.2f} ± {watched['half']:.2f} ms with {args.viewers} "
          f"viewers, {quiet1['late_ms']:.2f} ± {quiet1['half']:.2f} and {quiet2['late_ms']:.2f} ± "
          f"{quiet2['half']:.2f} ms without: ratio {watched['late_ms'] / base_late:.2f}")
    print(f"maggied's CPU: {watched['cpu']:.3f} s per s with viewers, {base_cpu:.3f} without: "
          f"ratio {watched['cpu'] / base_cpu:.2f}")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
