"""What watching the robot live costs it: Foxglove clients and Prometheus scrapes.

    python bench/live_views.py [--clients 5] [--seconds 60] [--time-scale 300]

One time-scaled ``maggied`` with ``[maggied.foxglove]`` and ``[maggied.metrics]`` lives a
window with nobody watching, then one of the same length with ``--clients`` Foxglove clients
subscribed to every channel (and reading every message) and a scrape of /metrics every
second. It prints, for each window, the decisions per wall second and the skills' mean
lateness (robot seconds past their nominal end, from the steps' own durations in the
decision log: what the stack's wall time costs a time-scaled robot), the lateness watched
against not as a ratio; the messages the clients received and the scrapes' times.

Wall times are this machine's; the ratios are measured in the same run.
"""

from __future__ import annotations

import argparse
import http.client
import json
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent.parent / "tests"))

from maggie_hw.service.doors.control_client import request  # noqa: E402

from service_helpers import Daemon  # noqa: E402


def status(sock: Path) -> dict:
    return request(sock, {"cmd": "status"}, timeout=30)["status"]


def watcher(url: str, stop: threading.Event, counts: list[int]) -> None:
    from websockets.sync.client import connect
    with connect(url, subprotocols=["foxglove.sdk.v1", "foxglove.websocket.v1"], open_timeout=30) as ws:
        subscribed: set[int] = set()
        next_id = 0
        while not stop.is_set():
            try:
                message = ws.recv(timeout=0.5)
            except TimeoutError:
                continue
            if isinstance(message, bytes):
                counts[0] += 1
                continue
            m = json.loads(message)
            if m.get("op") == "advertise":
                new = [c for c in m["channels"] if c["id"] not in subscribed]
                subs = []
                for c in new:
                    subscribed.add(c["id"])
                    subs.append({"id": next_id, "channelId": c["id"]})
                    next_id += 1
                ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))


def scraper(url: str, stop: threading.Event, times: list[float]) -> None:
    host, port = url.removeprefix("http://").split("/")[0].rsplit(":", 1)
    while not stop.is_set():
        start = time.monotonic()
        conn = http.client.HTTPConnection(host, int(port), timeout=10)
        conn.request("GET", "/metrics")
        conn.getresponse().read()
        conn.close()
        times.append(time.monotonic() - start)
        stop.wait(max(0.0, 1.0 - (time.monotonic() - start)))


def window(sock: Path, seconds: float) -> tuple[float, int, int]:
    """(wall seconds, updates at start, updates at end)."""
    first = status(sock)["updates"]
    t0 = time.monotonic()
    time.sleep(seconds)
    return time.monotonic() - t0, first, status(sock)["updates"]


def lateness(state: Path, actions: set[str]) -> list[float]:
    from maggie_hw.scenario import load_scenario
    from maggie_hw.service.state.decision_log import DecisionLog
    lab = load_scenario("lab")
    nominal = {a.name: a.duration_s for a in lab.actions if a.until is None}
    log = DecisionLog(state / "decisions.sqlite", create=False)
    try:
        return [(r["id"], r["duration_s"] - nominal[r["action"]]) for r in log.rows()
                if r["action"] in nominal and r["status"] == "succeeded" and r["action"] in actions]
    finally:
        log.close()


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--clients", type=int, default=5)
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--time-scale", type=float, default=300.0)
    a = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp)
        (d / "maggied.toml").write_text(
            f'[maggied]\nhardware = "sim"\ntime_scale = {a.time_scale}\nstate_dir = "state"\n'
            'socket = "ctl.sock"\n[maggied.foxglove]\naddress = "127.0.0.1:0"\n'
            '[maggied.metrics]\naddress = "127.0.0.1:0"\n')
        daemon = Daemon(d / "maggied.toml", stderr=subprocess.DEVNULL)
        proc = daemon.proc
        where = daemon.wait_ready("foxglove", "metrics")
        fox, metrics = where["foxglove"], where["metrics"]
        sock = d / "ctl.sock"
        try:
            print(f"maggied at time scale {a.time_scale:g}: {a.seconds:g} s watched by nobody, then "
                  f"{a.seconds:g} s by {a.clients} Foxglove clients and a scrape a second", flush=True)
            quiet = window(sock, a.seconds)
            stop, counts, scrapes = threading.Event(), [[0] for _ in range(a.clients)], []
            threads = [threading.Thread(target=watcher, args=(fox, stop, c), daemon=True) for c in counts]
            threads.append(threading.Thread(target=scraper, args=(metrics, stop, scrapes), daemon=True))
            for t in threads:
                t.start()
            time.sleep(2.0)
            watched = window(sock, a.seconds)
            stop.set()
            for t in threads:
                t.join(timeout=10)
        finally:
            proc.terminate()
            proc.wait(timeout=60)
        late = lateness(d / "state", {"idle", "remain", "dance", "go_to_player"})
    (q_s, q0, q1), (w_s, w0, w1) = quiet, watched
    q_late = [x for i, x in late if q0 < i <= q1]
    w_late = [x for i, x in late if w0 < i <= w1]
    qr, wr = (q1 - q0) / q_s, (w1 - w0) / w_s
    ql, wl = sum(q_late) / max(len(q_late), 1), sum(w_late) / max(len(w_late), 1)
    for name, rate, late_s, n in (("nobody watching", qr, ql, len(q_late)), ("watched", wr, wl, len(w_late))):
        print(f"{name:16s}: {rate:.2f} decisions per wall s, skills {late_s:.3f} robot-s late ({n} skills)")
    print(f"the skills' lateness, watched to not: {wl / ql if ql else float('nan'):.2f} x (the decisions a "
          "second follow the skills the robot chose, not the load)")
    print(f"the clients received {', '.join(str(c[0]) for c in counts)} messages; {len(scrapes)} scrapes, "
          f"the slowest {1000 * max(scrapes):.0f} ms")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
