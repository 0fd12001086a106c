"""Prometheus' /metrics of a running maggied: scraped twice, each time checked against the
journal, the decision log and the status; and the door's access off loopback."""

from __future__ import annotations

import http.client
import socket

import pytest
from prometheus_client.parser import text_string_to_metric_families

from maggie_hw.service.config import Address
from maggie_hw.service.core.counters import Tally
from maggie_hw.service.doors.control_client import request
from maggie_hw.service.doors.metrics import MetricsDoor, RobotCollector
from maggie_hw.service.doors.tokens import Tokens
from maggie_hw.service.state.decision_log import DecisionLog

from service_helpers import Daemon, durable_updates, wait_until, write_config


def scrape(url: str, headers: dict | None = None) -> dict[tuple[str, tuple], float]:
    """{(sample name, labels): value} of one scrape."""
    host, port = url.removeprefix("http://").split("/")[0].rsplit(":", 1)
    conn = http.client.HTTPConnection(host, int(port), timeout=30)
    try:
        conn.request("GET", "/metrics", headers=headers or {})
        r = conn.getresponse()
        assert r.status == 200 and r.getheader("Content-Type").startswith("text/plain")
        text = r.read().decode()
    finally:
        conn.close()
    return {(s.name, tuple(sorted(s.labels.items()))): s.value
            for family in text_string_to_metric_families(text) for s in family.samples}


def status(sock):
    return request(sock, {"cmd": "status"})["status"]


def paused_scrape(sock, url, state):
    """Pause the robot (its running skill ends first), scrape, and read what it left on disk."""
    assert request(sock, {"cmd": "pause"})["ok"]
    assert wait_until(lambda: status(sock)["state"] == "paused")
    assert wait_until(lambda: durable_updates(state / "journal.jsonl") == status(sock)["updates"])
    got, st = scrape(url), status(sock)
    log = DecisionLog(state / "decisions.sqlite", create=False)
    try:
        rows = list(log.rows())
    finally:
        log.close()
    return got, {**st, "journal_updates": durable_updates(state / "journal.jsonl")}, rows


def test_metrics_are_the_journals_the_logs_and_the_status(tmp_path):
    config = write_config(tmp_path, time_scale="500")
    config.write_text(config.read_text() + '[maggied.metrics]\naddress = "127.0.0.1:0"\n')
    sock, state = tmp_path / "ctl.sock", tmp_path / "state"
    d = Daemon(config)
    try:
        url = d.wait_for_each("maggied: ready", "maggied: metrics at")["maggied: metrics at"].split()[3]
        assert wait_until(lambda: status(sock)["doors"]["metrics"] == url.removesuffix("metrics"))
        assert wait_until(lambda: status(sock)["updates"] >= 5)
        one = paused_scrape(sock, url, state)
        assert request(sock, {"cmd": "resume"})["ok"]
        assert wait_until(lambda: status(sock)["updates"] >= one[1]["updates"] + 5)
        two = paused_scrape(sock, url, state)
    finally:
        assert d.terminate() == 0
    for got, st, rows in (one, two):
        assert got[("maggie_updates_total", ())] == st["updates"] == st["journal_updates"]
        skills = {k[1]: v for k, v in got.items() if k[0] == "maggie_skills_total"}
        assert sum(skills.values()) == len(rows)                 # a fresh state: every row this life
        by_outcome: dict[tuple, int] = {}
        for row in rows:
            key = (("action", row["action"]), ("status", row["status"]))
            by_outcome[key] = by_outcome.get(key, 0) + 1
        assert skills == by_outcome
        assert got[("maggie_wellbeing", ())] == pytest.approx(st["wellbeing"])
        assert got[("maggie_secure", ())] == float(st["wellbeing"] >= st["secure"])
        assert got[("maggie_hold", (("reason", "paused"),))] == 1.0
        assert got[("maggie_hold", (("reason", "estop"),))] == 0.0
        for drive, value in st["drives"].items():
            assert got[("maggie_drive", (("drive", drive),))] == pytest.approx(value)
        assert got[("maggie_level", (("level", "battery"),))] == pytest.approx(st["levels"]["battery"])
        assert all(got[("maggie_board_ready", (("board", b),))] == 1.0 for b in st["boards"])
        assert got[("maggie_state_bytes", ())] > got[("maggie_journal_bytes", ())] > 0
        assert ("process_start_time_seconds", ()) in got
    assert two[0][("maggie_updates_total", ())] > one[0][("maggie_updates_total", ())]


def test_off_loopback_a_scrape_needs_a_dashboard_token(tmp_path):
    assert Address("127.0.0.1", 9321).is_loopback and Address("::1", 9321).is_loopback
    assert not Address("0.0.0.0", 9321).is_loopback and not Address(unix=tmp_path / "m.sock").is_loopback
    op, vw = "o" * 43, "v" * 43
    sock = tmp_path / "metrics.sock"
    collector = RobotCollector(lambda: {"updates": 3, "state": "running"}, Tally().counters, tmp_path,
                               tmp_path / "journal.jsonl")
    door = MetricsDoor(Address(unix=sock), collector, Tokens(op, vw), hosts=("robot.lab",))
    door.start_serving()

    def get(headers: dict) -> tuple[int, str]:
        conn = http.client.HTTPConnection("robot.lab")
        conn.sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        conn.sock.settimeout(30)
        conn.sock.connect(str(sock))
        try:
            conn.request("GET", "/metrics", headers=headers)
            r = conn.getresponse()
            return r.status, r.read().decode()
        finally:
            conn.close()
    try:
        assert get({})[0] == 401
        assert get({"Authorization": "Bearer " + "x" * 43})[0] == 401
        status_, text = get({"Authorization": f"Bearer {vw}"})
        assert status_ == 200 and "maggie_updates_total 3.0" in text
    finally:
        door.stop_serving()


def test_the_console_status_lists_the_doors():
    from maggie_hw.ui.console import doors_said

    said = doors_said({"doors": {"dashboard": "http://127.0.0.1:8321/", "metrics": "http://127.0.0.1:9321/"}})
    assert said == "serving: dashboard http://127.0.0.1:8321/, metrics http://127.0.0.1:9321/metrics"
    assert doors_said({"doors": {"dashboard": None, "metrics": None}}) == ""
    said = doors_said({"doors": {"foxglove": "ws://127.0.0.1:8765", "process": {"restarts": 2}}})
    assert said == "serving: foxglove ws://127.0.0.1:8765 (the doors process started again 2×)"


def test_the_shipped_prometheus_files_name_only_metrics_the_robot_exports(tmp_path):
    """systemd/prometheus/: a scrape configuration and alert rules (out of the secure area for
    10 min, a board not ready, a hold, the disk nearly full, restarts). Every maggie_* name an
    expression uses is one /metrics serves; promtool checks both files where it is installed
    (Debian's prometheus package), a YAML parse where it is not."""
    import re
    import shutil
    import subprocess
    from pathlib import Path

    import yaml
    from prometheus_client import CollectorRegistry, ProcessCollector, generate_latest

    here = Path(__file__).parent.parent / "systemd" / "prometheus"
    rules = yaml.safe_load((here / "maggie-alerts.yml").read_text())
    scrape = yaml.safe_load((here / "maggie-scrape.yml").read_text())
    assert scrape["scrape_configs"][0]["metrics_path"] == "/metrics"
    assert scrape["scrape_configs"][0]["authorization"]["type"] == "Bearer"
    alerts = {r["alert"]: r["expr"] for g in rules["groups"] for r in g["rules"]}
    assert {"MaggieOutOfTheSecureArea", "MaggieBoardNotReady", "MaggieDiskNearlyFull"} <= set(alerts)
    st = {"updates": 1, "wellbeing": 14.0, "secure": 12.0, "boards": {"BASE": "ready"}, "state": "running",
          "drives": {"calm": 1.0}, "levels": {"battery": 90.0}, "dropped_frames": {"bad length": 1},
          "bus": {"reopens": 0}}
    registry = CollectorRegistry()
    registry.register(RobotCollector(lambda: st, Tally().counters, tmp_path, tmp_path / "journal.jsonl"))
    registry.register(ProcessCollector(registry=None))
    served = set(re.findall(r"^(\w+)", generate_latest(registry).decode(), re.MULTILINE))
    used = {n for expr in alerts.values() for n in re.findall(r"\b(maggie_\w+|process_\w+)", expr)}
    assert used and used <= served, used - served
    promtool = shutil.which("promtool")
    if promtool is None:
        return
    assert subprocess.run([promtool, "check", "rules", str(here / "maggie-alerts.yml")],
                          capture_output=True, text=True).returncode == 0
    (tmp_path / "token").write_text("t\n")
    config = (here / "maggie-scrape.yml").read_text().replace("/etc/prometheus/maggie-viewer.token",
                                                                str(tmp_path / "token"))
    (tmp_path / "maggie-scrape.yml").write_text(config)
    shutil.copy(here / "maggie-alerts.yml", tmp_path)
    done = subprocess.run([promtool, "check", "config", str(tmp_path / "maggie-scrape.yml")],
                          capture_output=True, text=True)
    assert done.returncode == 0, done.stdout + done.stderr


def raw_scrape(url: str) -> tuple[int, str]:
    host, port = url.removeprefix("http://").split("/")[0].rsplit(":", 1)
    conn = http.client.HTTPConnection(host, int(port), timeout=30)
    try:
        conn.request("GET", "/metrics")
        r = conn.getresponse()
        return r.status, r.read().decode()
    finally:
        conn.close()


def test_a_restart_is_no_reset_the_metrics_go_on_from_the_journal_while_the_boards_are_awaited(tmp_path):
    """The first scrape after a restart of a state at update 1,701 served
    ``maggie_updates_total 0.0`` and ``maggie_robot_seconds 0.0``: Prometheus recorded 369 → 0
    → 385 and ``increase()`` counted the restart as updates. Restarted on a bus where no board
    answers (it waits for them), the metrics are the journal's count and the robot time the
    state left off at — or 503 — never zeros; and no level nor Wb before a board has spoken
    (they were the scenario's initial 100 % and 20)."""
    from service_helpers import run_to_end
    config = write_config(tmp_path, time_scale="500")
    assert run_to_end(config, "--hours", "0.2").returncode == 0
    state = tmp_path / "state"
    updates = durable_updates(state / "journal.jsonl")
    assert updates > 0
    text = config.read_text().replace('hardware = "sim"', 'hardware = "can"').replace(
        "time_scale = 500", "time_scale = 1")
    config.write_text(text + '[maggied.metrics]\naddress = "127.0.0.1:0"\n'
                             '[maggied.bus]\ninterface = "virtual"\nchannel = "no-boards-here"\n')
    d = Daemon(config)
    try:
        url = d.wait_for("maggied: metrics at").split()[3]
        sock = tmp_path / "ctl.sock"
        assert wait_until(lambda: status(sock)["state"] in ("starting", "waiting for boards"))
        assert status(sock)["updates"] == updates
        code, body = raw_scrape(url)
        assert code in (200, 503), code
        if code == 200:
            got = {(s.name, tuple(sorted(s.labels.items()))): s.value
                   for family in text_string_to_metric_families(body) for s in family.samples}
            assert got[("maggie_updates_total", ())] == updates
            assert got[("maggie_robot_seconds", ())] == pytest.approx(status(sock)["robot_s"])
            assert got[("maggie_robot_seconds", ())] > 0
            # no board has spoken: the battery's 100 % and Wb would be the scenario's, not read
            assert not any(name in ("maggie_level", "maggie_wellbeing", "maggie_secure")
                           for name, _ in got), sorted(got)
            assert got[("maggie_hold", (("reason", "waiting for boards"),))] == 1.0
    finally:
        d.terminate()


def test_every_alert_rule_fires_when_it_should_and_not_when_it_should_not():
    """The shipped rules misfired: the disk alert at 475 MB, where retention is designed to
    hold a robot's state for ever; out of the secure area on a target's first sample (no
    ``for``) and during a deliberate e-stop; 4 starts in an hour not counted as more than 3;
    nothing when maggied is down. ``promtool test rules`` on systemd/prometheus/'s tests —
    each rule among them, each firing at least once and held back at least once."""
    import shutil
    import subprocess
    from pathlib import Path

    import yaml

    here = Path(__file__).parent.parent / "systemd" / "prometheus"
    rules = {r["alert"] for g in yaml.safe_load((here / "maggie-alerts.yml").read_text())["groups"]
             for r in g["rules"]}
    cases = [c for t in yaml.safe_load((here / "maggie-alerts.test.yml").read_text())["tests"]
             for c in t["alert_rule_test"]]
    fired = {c["alertname"] for c in cases if c["exp_alerts"]}
    held = {c["alertname"] for c in cases if not c["exp_alerts"]}
    assert fired == held == rules, (rules - fired, rules - held)
    promtool = shutil.which("promtool")
    if promtool is None:
        pytest.skip("promtool is not installed (Debian's prometheus package)")
    done = subprocess.run([promtool, "test", "rules", "maggie-alerts.test.yml"], cwd=here,
                          capture_output=True, text=True)
    assert done.returncode == 0, done.stdout + done.stderr
