"""The service under abuse: two services on one state directory, a hostile or merely busy
socket client, bad values and unusable directories, a disk that fills, SIGTERM too early."""

import contextlib
import errno
import json
import os
import resource
import socket
import sqlite3
import subprocess
import sys
import threading
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pytest

from maggie_hw.service.config import ServiceConfig
from maggie_hw.service.daemon import Service
from maggie_hw.service.doors import control
from maggie_hw.service.doors.control import ControlServer
from maggie_hw.service.doors.control_client import read_reply, request
from maggie_hw.service.state import journal as journal_file
from maggie_hw.service.state import learned
from maggie_hw.service.state import learning_store as journal

from service_helpers import Daemon, check_replay, journal_entries, run_to_end, wait_until, write_config


def status(path):
    return request(path, {"cmd": "status"}, timeout=10)["status"]


def one_line_error(done, *expected, status=2):
    """Exit status 2 (or ``status``), one line on stderr naming what is wrong, no traceback."""
    assert done.returncode == status, (done.returncode, done.stderr)
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in done.stderr, done.stderr
    for text in expected:
        assert text in lines[0], lines[0]
    return lines[0]


# -- one owner per state directory and per socket ------------------------------------------
def test_a_second_service_on_the_same_state_or_socket_is_refused(lab, tmp_path):
    config = write_config(tmp_path)
    first = Daemon(config, "--print-updates")
    first.wait_for("maggied: ready")
    first.wait_for("durable ")
    try:
        # the same state directory through another socket: under systemd, a predecessor
        # still ending — worth trying again (75), never given up on (2)
        line = one_line_error(run_to_end(config, "--socket", str(tmp_path / "other.sock")),
                              "in use by another maggied", f"pid {first.proc.pid}", "exit 75", status=75)
        assert "--fresh" not in line
        # the same socket for another state directory: the live socket is left alone
        line = one_line_error(run_to_end(config, "--state-dir", str(tmp_path / "other")),
                              str(tmp_path / "ctl.sock"), "another service answers")
        assert status(tmp_path / "ctl.sock")["state"] == "running"
        first.wait_for("durable ")
    finally:
        assert first.terminate() == 0
    check_replay(lab, tmp_path / "state")


# -- the control socket's bounds ------------------------------------------------------------
CAP = 16


@pytest.fixture
def server(tmp_path, monkeypatch):
    """A control server with a handler that records what it was asked."""
    monkeypatch.setattr(control, "REQUEST_TIMEOUT_S", 0.5)
    asked = []

    def handler(req):
        asked.append(req["cmd"])
        return {"echo": req["cmd"]}

    srv = ControlServer(tmp_path / "c.sock", handler, max_clients=CAP)
    srv.start_serving()
    yield srv, asked
    srv.stop_serving()


def connect(path):
    s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    s.settimeout(30)
    s.connect(str(path))
    return s


def reply_of(s):
    data = read_reply(s)
    return json.loads(data) if data else None


def test_connections_beyond_the_cap_are_told_so_and_closed(server, monkeypatch):
    """With every slot in a request (each has sent part of one), the next connection is told
    so and closed; a slot that frees serves the next."""
    srv, asked = server
    monkeypatch.setattr(control, "REQUEST_TIMEOUT_S", 120.0)   # the half requests stay, however slow
    held = []
    try:
        for _ in range(CAP):
            s = connect(srv.path)
            s.sendall(b'{"cmd": ')                         # a request begun, not finished
            held.append(s)
        assert wait_until(lambda: srv.in_requests == CAP)     # each one's first bytes read
        extra = connect(srv.path)
        reply = reply_of(extra)
        assert reply["ok"] is False and "too many clients" in reply["error"]
        assert extra.recv(1) == b""                        # and closed
        extra.close()
        held.pop().close()                                 # a slot frees: the next is served
        assert wait_until(lambda: request(srv.path, {"cmd": "status"}).get("ok"))
        assert srv.rejected >= 1 and asked == ["status"]
    finally:
        for s in held:
            s.close()


def test_a_new_client_takes_the_place_of_the_one_idle_the_longest(server, monkeypatch):
    srv, asked = server
    monkeypatch.setattr(control, "IDLE_TIMEOUT_S", 120.0)     # none leaves by itself meanwhile
    held = []
    try:
        for _ in range(CAP):
            s = connect(srv.path)
            s.sendall(b'{"cmd": "status"}\n')
            assert reply_of(s)["ok"]                       # served, and idle since
            held.append(s)
        assert request(srv.path, {"cmd": "pause"}, timeout=5) == {"ok": True, "echo": "pause"}
        assert held[0].recv(1) == b""                      # the first one made room
        held[1].sendall(b'{"cmd": "resume"}\n')           # the others are still served
        assert reply_of(held[1]) == {"ok": True, "echo": "resume"}
        assert srv.rejected == 0 and srv.refusals.counts == {"an idle client": 1}
    finally:
        for s in held:
            s.close()


def test_two_hundred_idle_clients_do_not_lock_the_console_out(tmp_path, monkeypatch):
    """One thread per connection, 16 at most: 200 idle clients (a monitoring script that leaks
    its connections) locked ``console status`` out for 10 s at a time. On the event loop
    every one of them is held, and a request is answered among them."""
    monkeypatch.setattr(control, "IDLE_TIMEOUT_S", 120.0)     # idle for the whole test, however slow
    srv = ControlServer(tmp_path / "c.sock", lambda req: {"echo": req["cmd"]}, max_clients=400)
    srv.start_serving()
    idle = []
    try:
        for n in range(200):
            idle.append(connect(srv.path))
            if n % 100 == 99:                   # within the listen backlog: accepted as they come
                assert wait_until(lambda: srv.clients == len(idle))
        assert request(srv.path, {"cmd": "status"}, timeout=5) == {"ok": True, "echo": "status"}
        assert srv.rejected == 0 and wait_until(lambda: srv.clients == 200)   # none turned away
    finally:
        for s in idle:
            s.close()
        srv.stop_serving()


def test_a_client_that_does_not_read_its_replies_is_dropped(server, monkeypatch):
    """Requests sent without ever reading the answers: the replies pile up in the socket until
    it is full, then the client has REQUEST_TIMEOUT_S to read before it is dropped."""
    srv, asked = server
    s = connect(srv.path)
    s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
    with s:
        assert wait_until(lambda: srv.clients == 1)
        s.settimeout(0.2)
        with contextlib.suppress(OSError):
            for _ in range(100000):
                s.sendall(b'{"cmd": "status"}\n')
        assert wait_until(lambda: srv.clients == 0)


def test_a_client_trickling_bytes_is_cut_off(server):
    srv, asked = server
    s = connect(srv.path)
    closed = False
    with s:
        for _ in range(600):                   # a byte every 50 ms, for 30 s at the very most
            try:
                s.sendall(b" ")
            except (BrokenPipeError, ConnectionResetError):
                closed = True                  # the server hung up on it
                break
            threading.Event().wait(0.05)
    assert closed and asked == []


def test_an_overlong_request_is_rejected_whole(server):
    srv, asked = server
    s = connect(srv.path)
    s.sendall(b"x" * (control.MAX_REQUEST + 1) + b'{"cmd": "pause"}\n')
    reply = reply_of(s)
    assert reply["ok"] is False and "longer than" in reply["error"]
    assert reply_of(s) is None                             # nothing else answered: closed
    s.close()
    assert "pause" not in asked


def test_a_request_nested_too_deeply_is_answered_like_any_malformed_one(server):
    srv, asked = server
    s = connect(srv.path)
    s.sendall(b"[" * 60000 + b"\n")
    reply = reply_of(s)
    assert reply["ok"] is False and "malformed JSON" in reply["error"]
    s.sendall(b'{"cmd": "status"}\n')                      # the connection goes on
    assert reply_of(s) == {"ok": True, "echo": "status"}
    s.close()


def test_fifty_simultaneous_console_calls_all_succeed(tmp_path):
    config = write_config(tmp_path, time_scale="500")
    d = Daemon(config)
    d.wait_for("maggied: ready")
    try:
        sock = tmp_path / "ctl.sock"
        with ThreadPoolExecutor(50) as pool:
            replies = list(pool.map(lambda _: request(sock, {"cmd": "status"}, timeout=30), range(50)))
        assert all(r["ok"] for r in replies), [r for r in replies if not r["ok"]][:3]
        # and from the command line, all at once
        procs = [subprocess.Popen([sys.executable, "-m", "maggie_hw.cli", "console", "--socket",
                                   str(sock), "status"], stdout=subprocess.DEVNULL,
                                  stderr=subprocess.PIPE, text=True) for _ in range(20)]
        for p in procs:
            assert p.wait(timeout=120) == 0, p.stderr.read()
    finally:
        assert d.terminate() == 0


def test_a_crowd_of_connections_cannot_exhaust_the_descriptors(lab, tmp_path):
    """At 64 descriptors, 60 connections held open: the service still writes its journal
    and its snapshot, and says how many it turned away."""
    config = write_config(tmp_path, time_scale="500")
    limit = (64, 64)
    d = Daemon(config, "--print-updates",
               preexec_fn=lambda: resource.setrlimit(resource.RLIMIT_NOFILE, limit))
    d.wait_for("maggied: ready")
    crowd = []
    try:
        for _ in range(60):
            with contextlib.suppress(OSError):
                s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
                s.setblocking(False)
                s.connect_ex(str(tmp_path / "ctl.sock"))
                crowd.append(s)
        for _ in range(3):
            d.wait_for("durable ")
        for s in crowd:
            s.close()
        crowd = []
        reply = request(tmp_path / "ctl.sock", {"cmd": "save"}, timeout=30)
        assert reply["ok"], reply
        d.wait_for("durable ")
    finally:
        for s in crowd:
            s.close()
        assert d.terminate() == 0
    check_replay(lab, tmp_path / "state")


def test_half_requests_and_idle_clients_beyond_every_share_cannot_starve_the_service(lab, tmp_path):
    """At 4,096 descriptors, 4,200 half requests on the dashboard took them all: ``console
    status`` timed out, a snapshot failed ("Too many open files") and asyncio wrote 752,629
    lines in 45 s. Here at 512 (every number scaled by 8): 600 half requests and 200 idle
    control clients at once, more than each door's share (``doors.budget``): the console is
    answered, a snapshot is written, and stderr has a line per kind of refusal."""
    from maggie_hw.service.doors.limits import budget

    config = write_config(tmp_path, time_scale="500")
    config.write_text(config.read_text() + '[maggied.dashboard]\naddress = "127.0.0.1:0"\n')
    limit = 512
    share = budget(limit)
    d = Daemon(config, preexec_fn=lambda: resource.setrlimit(resource.RLIMIT_NOFILE, (limit, limit)))
    url = d.wait_for_each("maggied: ready", "maggied: dashboard at")["maggied: dashboard at"].split()[3]
    host, port = url.removeprefix("http://").rstrip("/").rsplit(":", 1)
    held = []
    try:
        for _ in range(600):
            with contextlib.suppress(OSError):
                s = socket.create_connection((host, int(port)), timeout=30)
                s.sendall(b"GET / HTTP/1.1\r\nHost: 127.0.0.1\r\n")        # and nothing more
                held.append(s)
        held += hold_idle_connections(tmp_path / "ctl.sock", 200)
        assert len(held) > share.dashboard + share.control                 # beyond both shares
        reply = request(tmp_path / "ctl.sock", {"cmd": "status"}, timeout=5)
        assert reply["ok"] and reply["status"]["state"] == "running"
        assert request(tmp_path / "ctl.sock", {"cmd": "save"}, timeout=30)["ok"]
    finally:
        for s in held:
            s.close()
        code = d.terminate()
    err = d.stderr_now()
    assert code == 0, err[-2000:]
    assert "Too many open files" not in err and "out of system resource" not in err, err[-2000:]
    assert ("refused a connection" in err or "refused an idle connection" in err), err[-2000:]
    assert err.count("\n") < 20, err[-2000:]
    check_replay(lab, tmp_path / "state")


def hold_idle_connections(path, count):
    """``count`` connections to the control socket attempted and held, sending nothing."""
    held = []
    for _ in range(count):
        s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        s.setblocking(False)
        if s.connect_ex(str(path)) in (0, errno.EINPROGRESS):
            held.append(s)
        else:                                   # the backlog is full: attempted, not held
            s.close()
    return held


@pytest.mark.parametrize("idle", [CAP, 1000])
def test_an_estop_gets_through_whatever_the_control_clients_do(tmp_path, capsys, idle):
    """16 idle connections took every slot of the control socket: ``console estop`` waited
    2.5 s and failed with "too many clients". The e-stop has a datagram socket of its own."""
    from maggie_hw.cli import main
    config = write_config(tmp_path, time_scale="500")
    sock = tmp_path / "ctl.sock"
    d = Daemon(config)
    held = []
    try:
        d.wait_for("maggied: ready")
        held = hold_idle_connections(sock, idle)
        assert len(held) >= CAP
        try:
            request(sock, {"cmd": "status"}, timeout=0.5)
            locked_out = False
        except Exception:                          # noqa: BLE001 -- refused or unreachable
            locked_out = True
        capsys.readouterr()
        # answered within the client's deadline (0.5 s) or it fails: rc 0 means it came in time
        assert main(["console", "estop", "--socket", str(sock)]) == 0
        assert "e-stop engaged" in capsys.readouterr().out
        for s in held:
            s.close()
        held = []
        assert wait_until(lambda: status(sock)["state"] == "estop")
        st = status(sock)
        assert st["estop"] is True and st["skill"] is None
        print(f"\n{idle} idle clients (control socket locked out: {locked_out}): e-stop answered")
        assert main(["console", "release", "--socket", str(sock)]) == 0
        assert wait_until(lambda: status(sock)["state"] == "running")
    finally:
        for s in held:
            s.close()
        assert d.terminate() == 0


def test_the_estop_socket_takes_nothing_but_an_estop(tmp_path):
    from maggie_hw.service.doors.estop import estop_socket_path
    config = write_config(tmp_path, time_scale="500")
    d = Daemon(config)
    try:
        d.wait_for("maggied: ready")
        path = estop_socket_path(tmp_path / "ctl.sock")
        assert path.is_socket() and (path.stat().st_mode & 0o777) == 0o660
        with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM) as s:
            s.bind("")
            s.settimeout(10)
            for junk in (b'{"cmd": "release"}', b"\xff\xfe", b"[" * 400, b'{"cmd": 3}'):
                s.sendto(junk, str(path))
                reply = json.loads(s.recv(512))
                assert reply["ok"] is False and "only" in reply["error"]
        assert status(tmp_path / "ctl.sock")["estop"] is False
    finally:
        assert d.terminate() == 0
    assert not estop_socket_path(tmp_path / "ctl.sock").exists()     # removed with the service


# -- bad values and unusable places: one line, exit 2 ----------------------------------------
@pytest.mark.parametrize("value", ["0", "-1", "nan", "inf", "1e308"])
def test_bad_time_scale_on_the_command_line(tmp_path, maggied, value):
    one_line_error(maggied("--config", write_config(tmp_path), "--time-scale", value), "--time-scale")


@pytest.mark.parametrize("value", ["inf", "1e308", "0", "nan"])
def test_bad_time_scale_in_the_file(tmp_path, maggied, value):
    one_line_error(maggied("--config", write_config(tmp_path, time_scale=value)),
                   "maggied.time_scale", "maggied.toml:")


def test_state_dir_that_is_a_file(tmp_path, maggied):
    (tmp_path / "state").write_text("not a directory")
    line = one_line_error(maggied("--config", write_config(tmp_path)), "is not a directory")
    assert "--fresh" not in line


def test_socket_path_too_long_or_unusable(tmp_path, maggied):
    config = write_config(tmp_path)
    long = tmp_path / ("s" * 120 + ".sock")
    one_line_error(maggied("--config", config, "--socket", long), "at most 107 bytes")
    one_line_error(maggied("--config", config, "--socket", "/proc/maggie/control.sock"),
                   "/proc/maggie")
    one_line_error(maggied("--config", config, "--socket", "/proc/control.sock"),
                   "/proc/control.sock")


def test_an_adapter_that_is_not_there_is_worth_a_retry_a_bad_interface_is_not(tmp_path, maggied):
    config = write_config(tmp_path, hardware='"can"', time_scale="1")
    base = config.read_text()
    config.write_text(base + '[maggied.bus]\ninterface = "slcan"\nchannel = "/dev/maggie-unplugged"\n')
    done = maggied("--config", config)
    assert done.returncode == 75 and "cannot open the CAN bus" in done.stderr
    assert len(done.stderr.strip().splitlines()) == 1
    config.write_text(base + '[maggied.bus]\ninterface = "no-such-interface"\n')
    one_line_error(maggied("--config", config), "cannot open the CAN bus")


@pytest.mark.parametrize("line, expected", [
    ('bitrate = "fast"', 'maggied.bus.bitrate: expected a whole number >= 1, got "fast"'),
    ("bitrate = -500000", "maggied.bus.bitrate: expected a whole number >= 1"),
    ("bitrate = 1e6", "maggied.bus.bitrate: expected a whole number >= 1"),
    ("bitrate = true", "maggied.bus.bitrate: expected a whole number >= 1"),
])
def test_a_bad_bus_setting_is_a_configuration_error_not_worth_a_retry(tmp_path, maggied, line, expected):
    """A bitrate of "fast" used to exit 75 ("worth trying again"): systemd restarted it for
    ever. A mistake in the file is 2, naming the file and its line."""
    config = write_config(tmp_path, hardware='"can"', time_scale="1")
    config.write_text(config.read_text() + f'[maggied.bus]\ninterface = "slcan"\n'
                      f'channel = "/dev/maggie-unplugged"\n{line}\n')
    err = one_line_error(maggied("--config", config), expected)
    assert f"{config}:{len(config.read_text().splitlines())}" in err


@contextlib.contextmanager
def read_only(path: Path):
    """``path`` made unwritable, for root too (the immutable flag; chmod for anyone else)."""
    if os.geteuid() == 0:
        subprocess.run(["chattr", "+i", str(path)], check=True)
        try:
            yield
        finally:
            subprocess.run(["chattr", "-i", str(path)], check=True)
    else:
        mode = path.stat().st_mode
        path.chmod(0o555 if path.is_dir() else 0o444)
        try:
            yield
        finally:
            path.chmod(mode)


def test_read_only_state_directory(tmp_path):
    config = write_config(tmp_path)
    assert run_to_end(config, "--hours", "0.1").returncode == 0
    with read_only(tmp_path / "state"):
        line = one_line_error(run_to_end(config, "--hours", "0.2"), str(tmp_path / "state"))
    assert "--fresh" not in line


def test_read_only_decision_log_is_not_blamed_on_the_learning(tmp_path):
    config = write_config(tmp_path)
    assert run_to_end(config, "--hours", "0.1").returncode == 0
    log = tmp_path / "state" / "decisions.sqlite"
    with read_only(log):
        line = one_line_error(run_to_end(config, "--hours", "0.2"), str(log))
    assert "--fresh" not in line


def test_sigterm_while_waiting_for_the_boards_is_honoured_at_once(tmp_path):
    """A bus on which no board will ever answer: SIGTERM ends the wait (exit 0), where the
    boards' timeout would have ended it with an error."""
    config = write_config(tmp_path, hardware='"can"', time_scale="1")
    config.write_text(config.read_text() + '[maggied.bus]\ninterface = "virtual"\n'
                      'channel = "nobody-answers-here"\n')
    d = Daemon(config)
    d.wait_for("maggied ")
    rc = d.terminate()
    assert rc == 0, d.proc.stderr.read()
    assert "stopped before the boards were ready" in "\n".join(d.drain())


# -- a disk that fills up, in-process: the faults are injected where the writes happen -------
class InProcessService:
    def __init__(self, tmp_path: Path, **overrides) -> None:
        cfg = ServiceConfig(hardware="sim", time_scale=2000.0, state_dir=tmp_path / "state",
                            socket=tmp_path / "ctl.sock", snapshot_every=5, seed=5, **overrides)
        self.service = Service(cfg)
        self.socket = cfg.socket
        self.rc = None
        self.error = None
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()
        assert wait_until(lambda: self.socket.exists() and self._ready())

    def _ready(self):
        with contextlib.suppress(Exception):
            return status(self.socket)["state"] in ("running", "disk full")
        return False

    def _run(self):
        try:
            self.rc = self.service.run()
        except BaseException as exc:                       # noqa: BLE001 -- reported by stop()
            self.error = exc

    def stop(self) -> int:
        self.service.stop.set()
        if self.service.env is not None:
            self.service.env.request_cancel("test stopping")
        self.thread.join(120)
        assert not self.thread.is_alive() and self.error is None, self.error
        return self.rc


class Full:
    """While set, the disk is full: a journal write gets half its bytes out, then ENOSPC."""

    def __init__(self) -> None:
        self.on = threading.Event()
        self.tries = 0

    def append_all(self, fd, data, real=journal_file.append_all):
        if self.on.is_set():
            self.tries += 1
            os.write(fd, data[: len(data) // 2])
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        real(fd, data)

    def save_tables(self, *args, real=learned.save_tables, **kwargs):
        if self.on.is_set():
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        real(*args, **kwargs)


def complete(path):
    """Updates in the journal's complete lines (a write in progress has no newline yet)."""
    return path.read_bytes().count(b"\n") - 1


def rows(state_dir):
    with contextlib.closing(sqlite3.connect(state_dir / "decisions.sqlite")) as db:
        return db.execute("SELECT COUNT(*) FROM steps").fetchone()[0]


def test_disk_full_on_the_journal_holds_then_resumes(lab, tmp_path, monkeypatch, capsys):
    full = Full()
    monkeypatch.setattr(journal_file, "append_all", full.append_all)
    monkeypatch.setattr(learned, "save_tables", full.save_tables)
    state_dir, path = tmp_path / "state", tmp_path / "state" / "journal.jsonl"
    svc = InProcessService(tmp_path)
    assert wait_until(lambda: complete(path) >= 3)
    full.on.set()
    assert wait_until(lambda: status(svc.socket)["state"] == "disk full")
    st = status(svc.socket)
    assert "No space left" in st["problem"] and st["skill"] is None
    held_rows, held = rows(state_dir), complete(path)
    assert wait_until(lambda: full.tries >= 3)             # tried again and again ...
    assert rows(state_dir) == held_rows                    # ... and no skill started meanwhile
    assert complete(path) == held
    full.on.clear()
    assert wait_until(lambda: status(svc.socket)["state"] == "running")
    assert wait_until(lambda: complete(path) >= held + 2)
    assert svc.stop() == 0
    err = capsys.readouterr().err
    assert "disk full" in err and "written again" in err
    check_replay(lab, state_dir)            # every line whole: each half-written one was cut back


def test_disk_full_at_stop_loses_nothing_durable(lab, tmp_path, monkeypatch, capsys):
    full = Full()
    monkeypatch.setattr(journal_file, "append_all", full.append_all)
    monkeypatch.setattr(learned, "save_tables", full.save_tables)
    path = tmp_path / "state" / "journal.jsonl"
    svc = InProcessService(tmp_path)
    assert wait_until(lambda: complete(path) >= 3)
    full.on.set()
    assert wait_until(lambda: status(svc.socket)["state"] == "disk full")
    assert svc.stop() == 0                                 # SIGTERM while full: a clean stop
    assert "could not be written" in capsys.readouterr().err
    durable = len(journal_entries(path))                   # whole lines only, nothing torn
    full.on.clear()
    again = InProcessService(tmp_path)                     # and the next start resumes there
    assert f"resumed at update {durable} " in capsys.readouterr().out
    assert wait_until(lambda: complete(path) >= durable + 2)
    assert again.stop() == 0
    check_replay(lab, tmp_path / "state")


def sqlite_full():
    exc = sqlite3.OperationalError("database or disk is full")
    exc.sqlite_errorname = "SQLITE_FULL"
    return exc


class FullDatabase:
    """A decision log connection whose inserts (or, ``on_create``, its schema) fail as
    SQLite's do on a full disk."""

    def __init__(self, db, on_create=False) -> None:
        self.db = db
        self.on = threading.Event()
        self.on_create = on_create
        self.tries = 0

    def execute(self, sql, *args):
        if self.on.is_set() and sql.startswith("INSERT"):
            self.tries += 1
            raise sqlite_full()
        return self.db.execute(sql, *args)

    def executescript(self, script):
        if self.on_create:
            raise sqlite_full()
        return self.db.executescript(script)

    def __getattr__(self, name):
        return getattr(self.db, name)


def test_disk_full_on_the_decision_log_holds_then_resumes(lab, tmp_path):
    state_dir = tmp_path / "state"
    svc = InProcessService(tmp_path)
    log = svc.service.log
    full = log.db = FullDatabase(log.db)
    assert wait_until(lambda: rows(state_dir) >= 3)
    full.on.set()
    assert wait_until(lambda: status(svc.socket)["state"] == "disk full")
    assert "database or disk is full" in status(svc.socket)["problem"]
    held = complete(state_dir / "journal.jsonl")
    assert wait_until(lambda: full.tries >= 3)
    assert complete(state_dir / "journal.jsonl") == held   # the update waits for its row
    full.on.clear()
    assert wait_until(lambda: status(svc.socket)["state"] == "running")
    assert wait_until(lambda: complete(state_dir / "journal.jsonl") >= held + 2)
    assert svc.stop() == 0
    check_replay(lab, state_dir)                            # every update has its one row


def test_loading_a_device_or_a_fifo_is_answered_and_the_loop_goes_on(tmp_path):
    """``console load /dev/zero`` ended the service (MemoryError); a FIFO froze its loop
    (robot time stopped, the watchdog unfed, ``save`` timed out). Each is one error reply."""
    fifo = tmp_path / "x.npz"
    os.mkfifo(fifo)
    svc = InProcessService(tmp_path)
    try:
        for path, said in (("/dev/zero", "is a character device"), (str(fifo), "is a FIFO")):
            reply = request(svc.socket, {"cmd": "load", "path": path}, timeout=10)
            assert reply["ok"] is False and said in reply["error"] and path in reply["error"]
            before = status(svc.socket)["updates"]
            assert wait_until(lambda b=before: status(svc.socket)["updates"] > b)   # the loop goes on
            assert request(svc.socket, {"cmd": "save"}, timeout=10)["ok"] is True
    finally:
        assert svc.stop() == 0


def enospc(*args, **kwargs):
    raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))


class FullOnCreate:
    """sqlite3.connect on a full disk: the schema cannot be created."""

    def __init__(self, real=sqlite3.connect) -> None:
        self.real = real

    def __call__(self, *args, **kwargs):
        return FullDatabase(self.real(*args, **kwargs), on_create=True)


def test_a_fresh_state_on_a_full_disk_is_worth_a_retry(tmp_path, monkeypatch, capsys):
    """It exited 2, and with RestartPreventExitStatus=2 systemd never tried again once space
    was freed. A full disk at start is 75 (the unit restarts), in one line."""
    from maggie_hw.service import maggied as daemon
    config = write_config(tmp_path)
    with monkeypatch.context() as m:
        m.setattr(journal_file, "append_all", enospc)               # the journal's header
        assert daemon.main(["--config", str(config), "--hours", "0.1"]) == 75
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "No space left" in err[0] and "once space is freed" in err[0]
    with monkeypatch.context() as m:
        m.setattr(sqlite3, "connect", FullOnCreate())          # the decision log's schema
        assert daemon.main(["--config", str(config), "--hours", "0.1"]) == 75
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "database or disk is full" in err[0] and "exit 75" in err[0]
    assert daemon.main(["--config", str(config), "--hours", "0.1"]) == 0     # space again: it runs


class FailingOnCreate:
    """sqlite3.connect on a failing disk: the schema's write is an I/O error (what SQLite
    says of a full disk as often as not)."""

    def __init__(self, real=sqlite3.connect) -> None:
        self.real = real

    def __call__(self, *args, **kwargs):
        db = FullDatabase(self.real(*args, **kwargs), on_create=True)
        exc = sqlite3.OperationalError("disk I/O error")
        exc.sqlite_errorname = "SQLITE_IOERR_WRITE"

        def fail(script):
            raise exc
        db.executescript = fail
        return db


def test_a_failing_disk_or_a_read_only_filesystem_at_start_is_worth_a_retry(tmp_path, monkeypatch, capsys):
    """A cleanly stopped state on a full 8 MB tmpfs: "decisions.sqlite: cannot use the decision
    log: disk I/O error", exit 2, and systemd never tried again. An I/O error, a read-only
    filesystem (EROFS) are conditions that pass: 75; a directory one may not write is not: 2."""
    from maggie_hw.service import maggied as daemon
    from maggie_hw.service.state import opening as state_dir
    config = write_config(tmp_path)
    assert daemon.main(["--config", str(config), "--hours", "0.05"]) == 0
    capsys.readouterr()
    with monkeypatch.context() as m:
        m.setattr(sqlite3, "connect", FailingOnCreate())
        assert daemon.main(["--config", str(config), "--hours", "0.05"]) == 75
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "disk I/O error" in err[0] and "exit 75" in err[0], err

    def mkdir(*args, **kwargs):
        raise OSError(errno.EROFS, os.strerror(errno.EROFS))
    with monkeypatch.context() as m:
        m.setattr(state_dir.Path, "mkdir", mkdir)
        assert daemon.main(["--config", str(config), "--hours", "0.05"]) == 75
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "Read-only file system" in err[0] and "exit 75" in err[0], err

    def denied(*args, **kwargs):
        raise OSError(errno.EACCES, os.strerror(errno.EACCES))
    with monkeypatch.context() as m:
        m.setattr(state_dir.Path, "mkdir", denied)
        assert daemon.main(["--config", str(config), "--hours", "0.05"]) == 2
    assert "Permission denied" in capsys.readouterr().err


def test_a_first_plan_that_cannot_be_written_holds_the_robot(tmp_path, monkeypatch, capsys):
    """model-based's first plan failed to write on a full disk and the service went on,
    READY, with no plan and no word of it: the first skills ran on an empty plan."""
    full = threading.Event()
    full.set()
    real = journal.save_plan

    def save_plan(*args, **kwargs):
        if full.is_set():
            enospc()
        real(*args, **kwargs)

    monkeypatch.setattr(journal, "save_plan", save_plan)
    svc = InProcessService(tmp_path, policy="model-based")
    try:
        assert wait_until(lambda: status(svc.socket)["state"] == "disk full")
        st = status(svc.socket)
        assert "plan not written" in st["problem"]
        assert "No space left" in st["problem"] and st["model"]["plan"] is None
        assert st["updates"] == 0 and st["skill"] is None           # no skill on an empty plan
        full.clear()
        assert wait_until(lambda: status(svc.socket)["state"] == "running")
        assert wait_until(lambda: status(svc.socket)["updates"] >= 2)
        st = status(svc.socket)
        assert st["model"]["plan"]["version"] == 1 and st["model"]["plan"]["at"] == 0
    finally:
        assert svc.stop() == 0
    err = capsys.readouterr().err
    assert "plan not written" in err and "holding" in err and "written again" in err
