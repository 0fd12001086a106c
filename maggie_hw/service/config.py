"""The service's configuration file (TOML), validated with the scenario loader's care.

    [maggied]
    scenario = "lab"                  # bundled name or path
    policy = "oql"                    # oql, flat, no-collateral or model-based
    hardware = "can"                  # can: the bus below; sim: emulated boards in-process
    state_dir = "/var/lib/maggie"     # journal, snapshot, decision log
    socket = "/run/maggie/control.sock"
    time_scale = 1.0                  # robot seconds per wall second (sim hardware only)
    snapshot_every = 100              # updates between snapshots
    boards_timeout = 10.0             # seconds the boards have to answer at start (then exit
                                      # 75: systemd starts it again, still e-stopped if it was)
    seed = 0
    auto_exploit = true               # switch to exploit after the explore hours
    initial_tables = "lab-oql.npz"    # a fresh state starts from these (maggie train); optional
    world = "lab_field"               # sim hardware only: the scenario the emulated boards and
                                      # the robot's body (its skills, its drives) live in, when it
                                      # is not the one the learner is told (default: it is)

    [maggied.dashboard]               # the operator's page in a browser; off without this table
    address = "127.0.0.1:8321"        # host:port (loopback by default), or unix:PATH for a proxy
    max_viewers = 32                  # live pages at a time (the last one an operator's)
    hosts = ["robot.lab"]             # names it answers for besides its own host names and
                                      # addresses (a proxy's public name); others get 421

    [maggied.metrics]                 # Prometheus' /metrics; off without this table
    address = "127.0.0.1:9321"        # loopback by default (open to local users); elsewhere,
                                      # or unix:PATH for a proxy, a scrape needs a dashboard token

    [maggied.foxglove]                # the robot's channels live in Foxglove; off without it
    address = "127.0.0.1:8765"        # loopback only (the protocol has no access control)

    [maggied.retention]               # how much of its past the state directory keeps
    max_mb = 500                      # its files, at most (service.state.retention says what goes)
    keep_days = 0                     # also remove what ended this many robot-days ago (0: never)

    [maggied.bus]                     # keyword arguments of can.Bus(config_context="maggie")
    interface = "slcan"
    channel = "/dev/maggie-can"
    bitrate = 1000000

    [personality]                     # overrides of the scenario's [personality]
    explore = { hours = 4.0 }

Relative paths are relative to the config file. systemd's ``STATE_DIRECTORY`` and
``RUNTIME_DIRECTORY`` give the defaults of ``state_dir`` and ``socket``.
"""

from __future__ import annotations

import ipaddress
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from maggie_hw.clock import MAX_TIME_SCALE
from maggie_hw.decision.policies import LEARNING_POLICIES, MODEL_BASED
from maggie_hw.errors import ConfigError, ConfigFileError, MaggieError
from maggie_hw.loop.experiment import told_of
from maggie_hw.scenario import load_scenario
from maggie_hw.scenario.model import Scenario
from maggie_hw.tomlfile import TomlChecker, got, line_of, read_toml
from maggie_hw.wiring import check_boards

HARDWARE = ("can", "sim")
SERVICE_POLICIES = (*LEARNING_POLICIES, MODEL_BASED)
KEYS = {"scenario", "policy", "hardware", "state_dir", "socket", "time_scale", "snapshot_every",
        "boards_timeout", "seed", "auto_exploit", "bus", "initial_tables", "world", "dashboard", "retention",
        "metrics", "foxglove"}
METRICS_KEYS = {"address"}
DASHBOARD_KEYS = {"address", "max_viewers", "hosts"}
RETENTION_KEYS = {"max_mb", "keep_days"}


MB = 1_000_000


@dataclass(frozen=True)
class Retention:
    """``[maggied.retention]``: how much of its past the state directory keeps (see
    :mod:`maggie_hw.service.state.retention`, which keeps it)."""

    max_mb: float = 500.0
    keep_days: float = 0.0

    @property
    def segment_bytes(self) -> int:
        """The journal's live segment is closed at a snapshot once it is this long."""
        return max(int(self.max_mb * MB / 50), 4096)

    @property
    def log_bytes(self) -> int:
        """The live decision log is rotated between two steps once it is this long."""
        return max(int(self.max_mb * MB / 25), 8192)

    @property
    def wal_bytes(self) -> int:
        """The decision log's write-ahead log is put into it (checkpointed) and cut back once
        it is this long (SQLite's own 4 MB at most; a reader in the middle of a read delays it)."""
        return min(max(self.log_bytes // 4, 32_768), 4_096_000)


@dataclass
class ServiceConfig:
    source: str = "<defaults>"
    text: str = ""                    # the file's text, for the lines of errors found later
    scenario: str = "lab"
    policy: str = "oql"
    hardware: str = "can"
    state_dir: Path = field(default_factory=lambda: Path(os.environ.get("STATE_DIRECTORY",
                                                                        "/var/lib/maggie")))
    socket: Path = field(default_factory=lambda: Path(os.environ.get("RUNTIME_DIRECTORY", "/run/maggie"))
                         / "control.sock")
    time_scale: float = 1.0
    snapshot_every: int = 100
    boards_timeout_s: float = 10.0
    seed: int = 0
    auto_exploit: bool = True
    initial_tables: Path | None = None    # what a fresh state starts from
    world: str | None = None              # sim hardware: the emulated lab's own scenario
    bus: dict[str, Any] = field(default_factory=dict)
    dashboard: Address | None = None      # where the dashboard listens; None: it is off
    max_viewers: int = 32
    dashboard_hosts: tuple[str, ...] = ()
    metrics: Address | None = None        # where /metrics is served; None: it is off
    foxglove: Address | None = None       # where the Foxglove WebSocket server listens
    retention: Retention = field(default_factory=Retention)
    personality: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class Address:
    """Where the dashboard listens: a TCP host and port, or a Unix socket a proxy fronts."""
    host: str = "127.0.0.1"
    port: int = 8321
    unix: Path | None = None

    def __str__(self) -> str:
        if self.unix is not None:
            return f"unix:{self.unix}"
        return f"[{self.host}]:{self.port}" if ":" in self.host else f"{self.host}:{self.port}"

    @property
    def is_loopback(self) -> bool:
        """A TCP address on loopback (127.0.0.0/8, ::1, localhost): only this machine's users
        reach it. A Unix socket is not: a proxy may front it."""
        if self.unix is not None:
            return False
        if self.host == "localhost":
            return True
        try:
            return ipaddress.ip_address(self.host).is_loopback
        except ValueError:
            return False


def parse_address(text: str, base: Path) -> Address:
    """``host:port``, ``[v6]:port`` or ``unix:PATH`` (relative to ``base``); port 0: any free one."""
    if text.startswith("unix:"):
        if not text[5:]:
            raise ValueError("expected unix:PATH, got 'unix:'")
        return Address(unix=base / text[5:])
    host, sep, port = text.rpartition(":")
    if not sep or not host or not port.isdigit() or not 0 <= int(port) <= 65535:
        raise ValueError(f"expected host:port (e.g. 127.0.0.1:8321) or unix:PATH, got {text!r}")
    return Address(host=host.strip("[]"), port=int(port))


def load_config(path: str | Path | None) -> ServiceConfig:
    if path is None:
        return ServiceConfig()
    path = Path(path)
    raw, text = read_toml(path, ConfigFileError, "configuration file")
    check = TomlChecker(text, str(path), ConfigFileError)
    check.only(raw, "", {"maggied", "personality"})
    m = check.table(raw, "maggied", "maggied", required=False)
    check.only(m, "maggied", KEYS)
    d = ServiceConfig()
    base = path.parent
    key = "maggied"

    def a_path(name: str, default: Path) -> Path:
        if name not in m:
            return default
        value = m[name]
        if not isinstance(value, str) or not value:
            raise check.fail(f"{key}.{name}", f"expected a path, {got(value)}")
        return base / value

    scenario = check.string(m, "scenario", key, default=d.scenario)
    world = check.string(m, "world", key) if "world" in m else None
    dash = check.table(m, "dashboard", f"{key}.dashboard", required=False) if "dashboard" in m else None
    address, viewers, hosts = None, d.max_viewers, d.dashboard_hosts
    if dash is not None:
        check.only(dash, f"{key}.dashboard", DASHBOARD_KEYS)
        text = check.string(dash, "address", f"{key}.dashboard", default="127.0.0.1:8321")
        try:
            address = parse_address(text, base)
        except ValueError as exc:
            raise check.fail(f"{key}.dashboard.address", str(exc)) from None
        viewers = check.integer(dash, "max_viewers", f"{key}.dashboard", d.max_viewers, minimum=1)
        names = dash.get("hosts", [])
        if not isinstance(names, list) or not all(isinstance(n, str) and n and ":" not in n
                                                  and "/" not in n for n in names):
            raise check.fail(f"{key}.dashboard.hosts", f"expected a list of host names (no port), "
                                                       f"got {names!r}")
        hosts = tuple(names)
    def door(name: str, default: str) -> Address | None:
        """``[maggied.NAME] address = ...``, or None without the table."""
        if name not in m:
            return None
        dkey = f"{key}.{name}"
        table = check.table(m, name, dkey)
        check.only(table, dkey, METRICS_KEYS)
        try:
            return parse_address(check.string(table, "address", dkey, default=default), base)
        except ValueError as exc:
            raise check.fail(f"{dkey}.address", str(exc)) from None
    metrics = door("metrics", "127.0.0.1:9321")
    foxglove = door("foxglove", "127.0.0.1:8765")
    if foxglove is not None and not foxglove.is_loopback:
        raise check.fail(f"{key}.foxglove.address", f"{foxglove}: the Foxglove protocol has no access "
                         "control: loopback only (127.0.0.1:PORT; from elsewhere, an SSH tunnel)")
    retention = d.retention
    if "retention" in m:
        rkey = f"{key}.retention"
        kept = check.table(m, "retention", rkey)
        check.only(kept, rkey, RETENTION_KEYS)
        retention = Retention(
            max_mb=check.number(kept, "max_mb", rkey, default=retention.max_mb, positive=True),
            keep_days=check.number(kept, "keep_days", rkey, default=retention.keep_days, minimum=0.0))
    return ServiceConfig(
        source=str(path), text=text,
        scenario=str(base / scenario) if scenario.endswith(".toml") else scenario,
        policy=check.choice(m, "policy", key, SERVICE_POLICIES, d.policy),
        hardware=check.choice(m, "hardware", key, HARDWARE, d.hardware),
        state_dir=a_path("state_dir", d.state_dir), socket=a_path("socket", d.socket),
        time_scale=check.number(m, "time_scale", key, default=d.time_scale, positive=True,
                                maximum=MAX_TIME_SCALE),
        snapshot_every=check.integer(m, "snapshot_every", key, d.snapshot_every),
        boards_timeout_s=check.number(m, "boards_timeout", key, default=d.boards_timeout_s, positive=True,
                                      maximum=86400.0),
        seed=check.integer(m, "seed", key, d.seed),
        auto_exploit=check.boolean(m, "auto_exploit", key, d.auto_exploit),
        initial_tables=a_path("initial_tables", Path()) if "initial_tables" in m else None,
        world=None if world is None else str(base / world) if world.endswith(".toml") else world,
        bus=bus_table(check, m, f"{key}.bus"), dashboard=address, max_viewers=viewers,
        dashboard_hosts=hosts, metrics=metrics, foxglove=foxglove, retention=retention,
        personality=check.table(raw, "personality", "personality", required=False))


def prior_and_world(cfg: ServiceConfig) -> tuple[Scenario, Scenario]:
    """What the learner is told (the configuration's scenario, with its personality) and the
    world the emulated lab is (the prior, unless ``world`` names another: sim hardware only,
    and it must have the prior's structure)."""
    try:
        prior = load_scenario(cfg.scenario, cfg.personality, (cfg.source, cfg.text))
    except MaggieError as exc:
        if str(exc).startswith(cfg.source):
            raise
        raise ConfigError(f"{where(cfg, 'maggied.scenario')}: scenario: {exc}") from None
    on_the_boards(cfg, prior, prior, "scenario")
    if cfg.world is None:
        return prior, prior
    if cfg.hardware != "sim":
        raise ConfigError(f"{cfg.source}: world names the emulated lab's scenario: it needs "
                          "hardware = \"sim\" (the real robot lives in the real world)")
    try:
        world = load_scenario(cfg.world)
        told_of(world, prior)
    except MaggieError as exc:
        raise ConfigError(f"{where(cfg, 'maggied.world')}: world {cfg.world!r}: {exc}") from None
    on_the_boards(cfg, world, prior, "world")
    return prior, world


def where(cfg: ServiceConfig, key: str) -> str:
    """The configuration's file, and the line of ``key`` in it where it can be found."""
    line = line_of(cfg.text.splitlines(), key) if cfg.text else None
    return f"{cfg.source}:{line}" if line else cfg.source


def on_the_boards(cfg: ServiceConfig, world: Scenario, told: Scenario, key: str) -> None:
    """The robot's boards can carry ``world`` for a robot told ``told`` (both wired, alike),
    checked before anything is written: a world that cannot run here is one line naming the
    configuration's line, not a state begun and then left."""
    try:
        check_boards(world, told)
    except ConfigError as exc:
        raise ConfigError(f"{where(cfg, 'maggied.' + key)}: {exc}") from None


def bus_table(check: TomlChecker, m: dict[str, Any], key: str) -> dict[str, Any]:
    """``[maggied.bus]``: can.Bus's keyword arguments, passed on as they are but for those a
    mistake in would otherwise look like hardware that is not there yet (exit 75, retried for
    ever): the interface is a string, the bitrate a whole number of bit/s."""
    bus = dict(check.table(m, "bus", key, required=False))
    if "interface" in bus:
        check.string(bus, "interface", key)
    if "bitrate" in bus:
        check.integer(bus, "bitrate", key, 0, minimum=1)
    return bus
