"""The robot beside a crowd at its doors, alone and on a busy PC: what the crowd costs the robot.

    python bench/doors.py [--seconds 15] [--time-scale 50] [--hogs 4] [--only NAME,NAME] [--nofile 4096]
                          [--unit-weight]

One time-scaled ``maggied`` with the dashboard, the metrics and Foxglove on (at the unit's
``LimitNOFILE``), its frame log on (``--can-log``), lives a quiet window, then each attack in
turn, each window again beside ``--hogs`` CPU-bound processes (``yes > /dev/null``, four on
this machine's two cores, which alone make the robot lose no board). The attacks:

    dashboard-slow      1,200 connections from 30 addresses, a byte of a request head every 2 s
    dashboard-idle      2,600 connections from 60 addresses that say nothing
    dashboard-401       50 clients asking /api/status without a token, as fast as they can
    dashboard-both      the two at once (what lost the robot its boards when the doors were its own)
    foxglove-tcp        4,300 plain TCP connections to the Foxglove port, from 300 addresses
    foxglove-subscribe  a client subscribing to 100,000 unknown channel ids, again and again
    foxglove-malformed  10 clients sending malformed messages as fast as they can
    foxglove-unread     50 clients subscribed to every channel that never read a byte
    metrics-idle        64 idle connections to /metrics from Prometheus' own address
    control-idle        1,000 idle clients of the control socket (the robot process's own door)

For each window it prints what the robot's own files and doors say: boards lost (the
status, every 0.5 s, and stderr), the largest gap between two heartbeats of a board the
robot received (its frame log, at robot time, in wall ms), how late fixed-length skills ended
(its decision log), ``maggie console status``'s p99, the dashboard's E-STOP and the e-stop
datagram's latency (three of each at the window's end, each released by the console) and
how many were refused, stderr lines (a minute's worth, and the most of one kind), each
process's descriptors at the worst and after, whether every door listens after, and a
scrape of /metrics a second (how many failed). Ratios are against the quiet window of the
same run (with hogs, against the quiet window with hogs).

Wall times are this machine's; the comparisons are ratios measured in the same run.
"""

from __future__ import annotations

import argparse
import contextlib
import http.client
import json
import logging
import multiprocessing
import os
import re
import resource
import socket
import sqlite3
import subprocess
import sys
import tempfile
import threading
import time
from collections import Counter
from collections.abc import Callable
from pathlib import Path
from typing import Any

import can

sys.path.insert(0, str(Path(__file__).parent.parent / "tests"))

from maggie_hw.scenario import load_scenario  # noqa: E402
from maggie_hw.service.doors.control_client import request  # noqa: E402
from maggie_hw.service.doors.estop import estop_socket_path, send_estop  # noqa: E402

from service_helpers import Daemon  # noqa: E402

HEARTBEATS = {1794: "BASE", 1795: "BATTERY", 1796: "IR"}
OPERATOR_AT = "127.0.99.1"              # the operator's page: not one of the crowd's addresses
UNIT_NICE = -7                          # weight 4904 against a hog's 1024: the unit's CPUWeight=500
                                        # against the PC's other work (100), without systemd
DOORS = ("dashboard", "metrics", "foxglove")


def percentile(xs: list[float], q: float) -> float:
    xs = sorted(xs)
    return xs[min(len(xs) - 1, int(q * len(xs)))] if xs else float("nan")


def fds(pid: int | None) -> int:
    with contextlib.suppress(OSError, TypeError):
        return len(os.listdir(f"/proc/{pid}/fd"))
    return 0


class Held:
    """Sockets a crowd keeps open, reconnected when the robot cuts them off."""

    def __init__(self) -> None:
        self.stop = threading.Event()
        self.threads: list[threading.Thread] = []

    def run(self, target: Callable[[], None]) -> None:
        t = threading.Thread(target=target, daemon=True)
        t.start()
        self.threads.append(t)

    def end(self) -> None:
        self.stop.set()
        for t in self.threads:
            t.join(timeout=30)


def source(n: int, sources: int) -> str:
    k = n % sources
    return f"127.0.{1 + k // 250}.{1 + k % 250}"


def hold(crowd: Held, count: int, open_one: Callable[[int], socket.socket | None],
         trickle: bytes | None = None) -> None:
    """``count`` connections kept open by ``open_one(n)`` (each reopened when the robot cuts it
    off), sending ``trickle`` every 2 s where given (a slow request head)."""
    def keep() -> None:
        held: list[socket.socket] = []
        while not crowd.stop.is_set():
            alive = []
            for s in held:
                try:
                    gone = s.recv(1024) == b""
                except BlockingIOError:
                    gone = False
                except OSError:
                    gone = True
                if not gone and trickle is not None:
                    try:
                        s.send(trickle)
                    except OSError:
                        gone = True
                if gone:
                    s.close()
                else:
                    alive.append(s)
            held = alive
            for n in range(count - len(held)):
                if crowd.stop.is_set():
                    break
                if (s := open_one(n)) is not None:
                    s.setblocking(False)
                    held.append(s)
            crowd.stop.wait(2.0)
        for s in held:
            s.close()
    crowd.run(keep)


def hold_tcp(crowd: Held, host: str, port: int, count: int, sources: int, first: bytes = b"",
             trickle: bytes | None = None) -> None:
    """``count`` connections from ``sources`` addresses, each sending ``first``, then
    ``trickle`` every 2 s."""
    def open_one(n: int) -> socket.socket | None:
        with contextlib.suppress(OSError):
            s = socket.create_connection((host, port), timeout=2, source_address=(source(n, sources), 0))
            if first:
                s.sendall(first)
            return s
        return None
    hold(crowd, count, open_one, trickle)


def hold_unix(crowd: Held, path: str, count: int) -> None:
    """``count`` connections to a Unix socket that say nothing."""
    def open_one(n: int) -> socket.socket | None:
        s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        s.setblocking(False)
        if s.connect_ex(path) in (0, 115):            # connected, or in progress
            return s
        s.close()
        return None
    hold(crowd, count, open_one)


def flood_http(crowd: Held, host: str, port: int, clients: int, path: str) -> None:
    def ask() -> None:
        while not crowd.stop.is_set():
            with contextlib.suppress(OSError, http.client.HTTPException):
                conn = http.client.HTTPConnection(host, port, timeout=5)
                conn.request("GET", path)
                conn.getresponse().read()
                conn.close()
    for _ in range(clients):
        crowd.run(ask)


def foxglove_clients(crowd: Held, url: str, clients: int, act: str) -> None:
    from websockets.sync.client import connect

    huge = json.dumps({"op": "subscribe", "subscriptions": [              # made once: 3 MB
        {"id": i, "channelId": 100_000 + i} for i in range(100_000)]})

    def one() -> None:
        while not crowd.stop.is_set():
            try:
                with connect(url, subprotocols=["foxglove.sdk.v1"], open_timeout=10, close_timeout=1,
                             max_size=None) as ws:
                    if act == "unread":
                        ws.socket.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
                    ws.recv(timeout=10)
                    if act == "subscribe":
                        ws.send(huge)
                        with contextlib.suppress(Exception):
                            while True:
                                ws.recv(timeout=5)
                    elif act == "malformed":
                        while not crowd.stop.is_set():
                            ws.send('{"op": "' + "x" * 200 + '", "garbage": [')
                    else:                           # unread: subscribe to everything, read nothing
                        ws.send(json.dumps({"op": "subscribe", "subscriptions": [
                            {"id": i, "channelId": i} for i in range(1, 64)]}))
                        crowd.stop.wait()
            except Exception:                       # noqa: BLE001 -- cut off: come back
                crowd.stop.wait(0.5)
    for _ in range(clients):
        crowd.run(one)


ATTACKS: dict[str, Callable[[Held, dict[str, Any]], Any]] = {
    "dashboard-slow": lambda c, d: hold_tcp(c, *d["dashboard"], 1200, 30, b"GET / HTTP/1.1\r\n", b"X"),
    "dashboard-idle": lambda c, d: hold_tcp(c, *d["dashboard"], 2600, 60),
    "dashboard-401": lambda c, d: flood_http(c, *d["dashboard"], 50, "/api/status"),
    "dashboard-both": lambda c, d: (hold_tcp(c, *d["dashboard"], 1200, 30, b"GET / HTTP/1.1\r\n", b"X"),
                                    flood_http(c, *d["dashboard"], 50, "/api/status")),
    "foxglove-tcp": lambda c, d: hold_tcp(c, *d["foxglove"], 4300, 300),
    "foxglove-subscribe": lambda c, d: foxglove_clients(c, d["foxglove_url"], 1, "subscribe"),
    "foxglove-malformed": lambda c, d: foxglove_clients(c, d["foxglove_url"], 10, "malformed"),
    "foxglove-unread": lambda c, d: foxglove_clients(c, d["foxglove_url"], 50, "unread"),
    "metrics-idle": lambda c, d: hold_tcp(c, *d["metrics"], 64, 1),
    "control-idle": lambda c, d: hold_unix(c, d["control"], 1000),
}


def attack(name: str, doors: dict[str, Any]) -> None:
    """In the crowd's own process: the attack, until it is terminated."""
    resource.setrlimit(resource.RLIMIT_NOFILE, (resource.getrlimit(resource.RLIMIT_NOFILE)[1],) * 2)
    logging.getLogger("websockets").setLevel(logging.CRITICAL)     # its own clients, cut off
    crowd = Held()
    ATTACKS[name](crowd, doors)
    threading.Event().wait()


def host_port(url: str) -> tuple[str, int]:
    host, port = url.split("//", 1)[1].rstrip("/").rsplit(":", 1)
    return host, int(port)


class Robot:
    """The maggied under test, and what its doors and files say."""

    def __init__(self, d: Path, a: argparse.Namespace) -> None:
        self.d, self.sock = d, d / "ctl.sock"
        (d / "maggied.toml").write_text(
            f'[maggied]\nhardware = "sim"\ntime_scale = {a.time_scale}\nstate_dir = "state"\n'
            'socket = "ctl.sock"\n' + "".join(f'[maggied.{n}]\naddress = "127.0.0.1:0"\n' for n in DOORS))
        self.err = open(d / "stderr", "w+")  # noqa: SIM115 -- read back as the run goes
        def limits() -> None:
            resource.setrlimit(resource.RLIMIT_NOFILE, (a.nofile, a.nofile))
            if a.unit_weight:
                os.nice(UNIT_NICE)
        self.daemon = Daemon(d / "maggied.toml", "--can-log", str(d / "frames.log"), stderr=self.err,
                             preexec_fn=limits)
        self.proc = self.daemon.proc
        self.daemon.wait_ready(*DOORS)
        deadline = time.monotonic() + 60                   # ... and the robot has heard them say so
        while not all((st := self.status())["doors"].get(n) for n in DOORS):
            assert time.monotonic() < deadline and self.proc.poll() is None, "the doors were not reported"
            time.sleep(0.2)
        doors = st["doors"]
        dash = request(self.sock, {"cmd": "dashboard"})["dashboard"]
        self.doors = {"dashboard": host_port(doors["dashboard"]), "metrics": host_port(doors["metrics"]),
                      "foxglove": host_port(doors["foxglove"]), "foxglove_url": doors["foxglove"],
                      "operator": dash["operator"], "control": str(self.sock)}
        self.err_at = 0

    def status(self) -> dict[str, Any]:
        return request(self.sock, {"cmd": "status"}, timeout=30)["status"]

    def doors_pid(self) -> int | None:
        with contextlib.suppress(Exception):
            return self.status()["doors"]["process"]["pid"]
        return None

    def new_stderr(self) -> list[str]:
        self.err.flush()
        text = Path(self.err.name).read_text()
        lines = text[self.err_at:].splitlines()
        self.err_at = len(text)
        return lines

    def dashboard_estop(self) -> tuple[float, bool]:
        """The operator's page presses E-STOP — from its own device (another address than the
        crowd's, which comes from the robot PC itself)."""
        host, port = self.doors["dashboard"]
        t = time.monotonic()
        try:
            conn = http.client.HTTPConnection(host, port, timeout=10, source_address=(OPERATOR_AT, 0))
            conn.request("POST", "/api/estop", body=b"{}", headers={
                "Authorization": f"Bearer {self.doors['operator']}", "Content-Type": "application/json",
                "X-CSRF-Token": csrf(self.doors["operator"])})
            ok = conn.getresponse().status == 200
            conn.close()
        except OSError:
            ok = False
        return time.monotonic() - t, ok

    def datagram_estop(self) -> tuple[float, bool]:
        t = time.monotonic()
        try:
            ok = bool(send_estop(estop_socket_path(self.sock), timeout=5).get("ok"))
        except Exception:                              # noqa: BLE001 -- a failure to count
            ok = False
        return time.monotonic() - t, ok

    def release(self) -> None:
        request(self.sock, {"cmd": "release"}, timeout=30)

    def stop(self) -> int:
        self.proc.terminate()
        return self.proc.wait(timeout=60)


def csrf(token: str) -> str:
    from maggie_hw.service.doors.tokens import Tokens
    return Tokens.csrf(token)


def window(robot: Robot, seconds: float) -> dict[str, Any]:
    """``seconds`` of the robot's life, watched; then the e-stop's probes."""
    times, failures, lost, worst = [], 0, 0, {"robot": 0, "doors": 0}
    scrapes = [0, 0]
    first = robot.status()
    t0 = time.monotonic()
    next_scrape = t0
    while time.monotonic() - t0 < seconds:
        start = time.monotonic()
        try:
            st = request(robot.sock, {"cmd": "status"}, timeout=5)["status"]
            lost += any(h != "ready" for h in st["boards"].values())
        except Exception:                               # noqa: BLE001 -- a failure to count
            failures += 1
        times.append(time.monotonic() - start)
        worst["robot"] = max(worst["robot"], fds(robot.proc.pid))
        worst["doors"] = max(worst["doors"], fds(robot.doors_pid()))
        if time.monotonic() >= next_scrape:              # Prometheus, once a second
            scrapes[0] += 1
            with contextlib.suppress(OSError, http.client.HTTPException):
                conn = http.client.HTTPConnection(*robot.doors["metrics"], timeout=5)
                conn.request("GET", "/metrics")
                scrapes[1] += conn.getresponse().status == 200
                conn.close()
            next_scrape += 1.0
        time.sleep(max(0.0, 0.5 - (time.monotonic() - start)))
    last = robot.status()
    probes: dict[str, list[tuple[float, bool]]] = {"dashboard": [], "datagram": []}
    for _ in range(3):
        for name, probe in (("dashboard", robot.dashboard_estop), ("datagram", robot.datagram_estop)):
            probes[name].append(probe())
            robot.release()
    return {"times": times, "failures": failures, "lost": lost, "fds": worst, "scrapes": scrapes,
            "span": (first["robot_s"], last["robot_s"]), "probes": probes, "wall": time.monotonic() - t0}


def heartbeat_gaps(frames: Path, scale: float) -> list[tuple[float, float]]:
    """(robot time, the gap before it in wall seconds) of every heartbeat the robot received."""
    last: dict[str, float] = {}
    out = []
    for msg in can.LogReader(str(frames)):
        board = HEARTBEATS.get(msg.arbitration_id)
        if board is None or not msg.is_rx:
            continue
        if board in last:
            out.append((msg.timestamp, (msg.timestamp - last[board]) / scale))
        last[board] = msg.timestamp
    return out


def lateness(state: Path, spans: list[tuple[float, float]], scale: float) -> list[float]:
    """Mean wall seconds each window's fixed-length skills ended late (none: nan)."""
    lab = load_scenario("lab")
    fixed = {a.name: a.duration_s for a in lab.actions if a.duration_s and not a.until}
    with contextlib.closing(sqlite3.connect(f"file:{state / 'decisions.sqlite'}?mode=ro", uri=True)) as db:
        rows = db.execute("SELECT time_s, duration_s, action, status FROM steps").fetchall()
    out = []
    for a, b in spans:
        late = [d - fixed[act] for t, d, act, st in rows if a <= t < b and act in fixed and st == "succeeded"]
        out.append(sum(late) / len(late) / scale if late else float("nan"))
    return out


def hogs(n: int) -> list[subprocess.Popen[bytes]]:
    return [subprocess.Popen(["yes"], stdout=subprocess.DEVNULL) for _ in range(n)]


def kinds(lines: list[str]) -> Counter[str]:
    return Counter(re.sub(r"[\d.:]+", "#", line)[:70] for line in lines)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=15.0, help="length of each window (wall s)")
    ap.add_argument("--time-scale", type=float, default=50.0)
    ap.add_argument("--hogs", type=int, default=4, help="CPU-bound processes beside the second window "
                                                        "of each kind (0: none)")
    ap.add_argument("--only", default="", help="attacks to run, by name (default: all)")
    ap.add_argument("--nofile", type=int, default=4096, help="maggied's descriptor limit (the unit's)")
    ap.add_argument("--unit-weight", action="store_true",
                    help=f"run maggied at nice {UNIT_NICE} (root only), as the shipped unit's CPUWeight=500 "
                         "weighs the service against the PC's other work; without it, the two weigh alike")
    a = ap.parse_args()
    if a.unit_weight and os.geteuid() != 0:
        ap.error("--unit-weight: only root may raise a process's CPU weight")
    logging.getLogger("websockets").setLevel(logging.CRITICAL)     # the crowd's own clients, cut off
    names = [n for n in (a.only.split(",") if a.only else ATTACKS) if n]
    unknown = [n for n in names if n not in ATTACKS]
    if unknown:
        ap.error(f"--only: unknown attack {', '.join(unknown)} (attacks: {', '.join(ATTACKS)})")
    soft, hard = resource.getrlimit(resource.RLIMIT_NOFILE)
    resource.setrlimit(resource.RLIMIT_NOFILE, (hard, hard))
    plan = [("quiet", 0)] + ([("quiet", a.hogs)] if a.hogs else [])
    for n in names:
        plan += [(n, 0)] + ([(n, a.hogs)] if a.hogs else [])
    results: list[tuple[str, int, dict[str, Any]]] = []
    with tempfile.TemporaryDirectory() as tmp:
        robot = Robot(Path(tmp), a)
        print(f"maggied at time scale {a.time_scale:g}, LimitNOFILE {a.nofile}"
              + (f", nice {UNIT_NICE} (the unit's CPU weight)" if a.unit_weight else "")
              + f", windows of {a.seconds:g} s; {len(plan)} windows", flush=True)
        try:
            for name, hogged in plan:
                busy = hogs(hogged)
                crowd = None
                try:
                    if name != "quiet":                     # the crowd: a process of its own, as a
                        crowd = multiprocessing.Process(target=attack, args=(name, robot.doors))
                        crowd.start()                       # crowd on the PC is
                        time.sleep(3.0)                    # the crowd gathers
                    robot.new_stderr()
                    w = window(robot, a.seconds)
                    w["stderr"] = robot.new_stderr()
                finally:
                    if crowd is not None:
                        crowd.terminate()
                        crowd.join(timeout=60)
                    for p in busy:
                        p.kill()
                        p.wait()
                time.sleep(3.0)                            # the crowd's connections closed
                st = robot.status()
                w["after"] = {"robot": fds(robot.proc.pid), "doors": fds(robot.doors_pid()),
                              "listening": all(st["doors"].get(n) for n in DOORS),
                              "restarts": st["doors"]["process"]["restarts"]}
                results.append((name, hogged, w))
                print(f"  {name}{f' + {hogged} hogs' if hogged else ''}: done", flush=True)
        finally:
            code = robot.stop()
        gaps = heartbeat_gaps(Path(tmp) / "frames.log", a.time_scale)
        late = lateness(Path(tmp) / "state", [w["span"] for _, _, w in results], a.time_scale)
    report(results, gaps, late, code)
    return 0 if code == 0 else 1


def report(results: list[tuple[str, int, dict[str, Any]]], gaps: list[tuple[float, float]],
           late: list[float], code: int) -> None:
    quiet = {h: i for i, (n, h, _) in enumerate(results) if n == "quiet"}
    widest = []
    for _, _, w in results:
        a, b = w["span"]
        widest.append(max((g for t, g in gaps if a <= t < b), default=float("nan")))
    print()
    print("| window | boards lost | heartbeat gap, ms (× quiet) | skills late, ms (× quiet) | status p99 ms "
          "| E-STOP ms, dashboard / datagram (refused) | stderr lines/min (most of a kind) "
          "| fds robot / doors: worst, after | doors listen after | scrapes failed |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for i, (name, hogged, w) in enumerate(results):
        q = quiet.get(hogged, 0)
        scale_late = late[i] / late[q] if late[q] and late[q] == late[q] else float("nan")
        probes = w["probes"]
        dash = max(t for t, _ in probes["dashboard"]) * 1000
        dgram = max(t for t, _ in probes["datagram"]) * 1000
        refused = sum(not ok for p in probes.values() for _, ok in p)
        lost = w["lost"] + sum(" lost" in line for line in w["stderr"])
        per_min = len(w["stderr"]) * 60 / w["wall"]
        restarts = w["after"]["restarts"]
        listen = ("yes" if w["after"]["listening"] else "NO") + \
            (f" (doors restarted {restarts}×)" if restarts else "")
        most = max(kinds(w["stderr"]).values(), default=0) * 60 / w["wall"]
        print(f"| {name}{f' + {hogged} hogs' if hogged else ''} | {lost} | {1000 * widest[i]:.0f} "
              f"({widest[i] / widest[q]:.2f}×) | {1000 * late[i]:.1f} ({scale_late:.2f}×) "
              f"| {1000 * percentile(w['times'], 0.99):.0f} | {dash:.0f} / {dgram:.0f} ({refused}) "
              f"| {per_min:.1f} ({most:.1f}) | {w['fds']['robot']} / {w['fds']['doors']}, "
              f"{w['after']['robot']} / {w['after']['doors']} | {listen} "
              f"| {w['scrapes'][0] - w['scrapes'][1]} of {w['scrapes'][0]} |")
    print(f"\nmaggied's exit status {code}")
    for name, hogged, w in results:
        for line, n in kinds(w["stderr"]).most_common(3):
            print(f"  {name}{f' + {hogged}' if hogged else ''}: {n}× {line}")


if __name__ == "__main__":
    raise SystemExit(main())
