"""The files a lab installs on the robot PC: the systemd unit, the udev rules, the
systemd-networkd file and the example configuration."""

import configparser
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from maggie_hw.service.config import load_config

ROOT = Path(__file__).parent.parent
UNIT = ROOT / "systemd" / "maggied.service"
RULES = ROOT / "udev" / "99-maggie-can.rules"
NETWORK = ROOT / "systemd" / "80-maggiecan.network"


def unit_sections(path):
    parser = configparser.ConfigParser(strict=False, interpolation=None, delimiters=("=",))
    parser.optionxform = str
    parser.read_string(path.read_text())
    return parser


def test_unit_has_what_the_service_needs():
    u = unit_sections(UNIT)["Service"]
    assert u["Type"] == "notify" and u["WatchdogSec"] and u["Restart"] == "on-failure"
    for key in ("StateDirectory", "RuntimeDirectory", "ConfigurationDirectory"):
        assert u[key] == "maggie"
    assert u["User"] == "maggie" and "dialout" in u["SupplementaryGroups"]
    text = UNIT.read_text()
    assert not re.search(r"^PrivateDevices=", text, re.M)
    allows = re.findall(r"^DeviceAllow=(\S+)", text, re.M)
    assert allows == ["/dev/maggie-can"] and not any(c in "".join(allows) for c in "*?[")
    assert "AF_CAN" in u["RestrictAddressFamilies"]        # socketcan stays a configuration away
    assert u["ExecStart"].split()[0].endswith("/maggied")
    # the documentation it names is this project's README, installed where the README says
    doc = unit_sections(UNIT)["Unit"]["Documentation"]
    assert doc == "file:///usr/share/doc/maggie-hw/README.md"
    assert "README.md /usr/share/doc/maggie-hw/README.md" in (ROOT / "docs" / "service.md").read_text()


def test_systemd_analyze_verify(tmp_path):
    tool = shutil.which("systemd-analyze")
    if tool is None:
        pytest.skip("systemd-analyze is not installed on this machine")
    maggied = shutil.which("maggied") or str(Path(sys.executable).with_name("maggied"))
    if not Path(maggied).exists():
        pytest.skip("the maggied entry point is not installed (run through `make test`)")
    unit = tmp_path / "maggied.service"
    unit.write_text(UNIT.read_text().replace("/opt/maggie-hw/venv/bin/maggied", maggied))
    done = subprocess.run([tool, "verify", str(unit)], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    assert "maggied.service" not in done.stderr, done.stderr     # no warning about the unit


def test_unit_restarts_while_the_adapter_is_away_never_on_a_configuration_error():
    units = unit_sections(UNIT)
    u = units["Service"]
    assert u["Restart"] == "on-failure" and u["RestartPreventExitStatus"].split() == ["2"]
    assert units["Unit"]["StartLimitIntervalSec"] == "0"       # no start limit to run into
    assert int(u["LimitNOFILE"]) >= 1024


def test_the_doors_shares_of_the_units_descriptor_limit_leave_the_service_its_own():
    """The unit's LimitNOFILE is the limit the doors' shares are cut from, in each process:
    at 4096, 1984 control clients in the robot's (the rest kept for its own files); 256
    Foxglove clients (two descriptors each), 64 scrapers and 3391 dashboard connections in
    the doors process, 128 kept for its own (docs/service.md says these numbers)."""
    from maggie_hw.service.doors.limits import METRICS_MAX, RESERVED_FDS, budget

    limit = int(unit_sections(UNIT)["Service"]["LimitNOFILE"])
    share = budget(limit)
    assert (limit, share.control, share.foxglove, share.dashboard) == (4096, 1984, 256, 3391)
    assert share.control + RESERVED_FDS <= limit // 2 + RESERVED_FDS             # the robot's own half
    assert share.dashboard + 2 * share.foxglove + METRICS_MAX + RESERVED_FDS <= limit
    small = budget(64)                                  # a tight limit still leaves half
    assert small.control <= 16 and small.dashboard + 2 * small.foxglove <= 32 and small.control >= 4


def test_refusals_are_one_line_per_kind_at_most_once_a_minute_with_the_count_since():
    from maggie_hw.service.doors.limits import Refusals

    now, lines = [0.0], []
    r = Refusals("dashboard", repeat_s=60.0, now=lambda: now[0], write=lines.append)
    for _ in range(500):
        r.refuse("a malformed request", "400, message: bad header")
    r.refuse("a slow client")
    now[0] = 61.0
    r.refuse("a malformed request", "400")
    assert lines == ["dashboard: refused a malformed request: 400, message: bad header",
                     "dashboard: refused a slow client",
                     "dashboard: refused a malformed request: 400 (and 499 more in the last 60 s)"]
    assert r.counts == {"a malformed request": 501, "a slow client": 1} and r.total() == 502


def test_unit_exposure_is_low(tmp_path):
    tool = shutil.which("systemd-analyze")
    if tool is None:
        pytest.skip("systemd-analyze is not installed on this machine")
    unit = tmp_path / "maggied.service"
    unit.write_text(UNIT.read_text())
    done = subprocess.run([tool, "security", "--offline=yes", str(unit)], capture_output=True,
                          text=True)
    found = re.search(r"Overall exposure level for maggied\.service: (\d+\.\d+)", done.stdout)
    assert found, done.stdout + done.stderr
    # 1.3, and 0.1 more for the one system call of @resources let through on purpose:
    # setpriority, with which the doors process lowers its own CPU weight (the robot first)
    assert float(found.group(1)) <= 1.4, done.stdout
    resources = [ln for ln in done.stdout.splitlines() if "SystemCallFilter=~@resources" in ln]
    assert all("setpriority" in ln for ln in resources), resources


def test_unit_bounds_the_memory_it_may_take():
    u = unit_sections(UNIT)["Service"]
    high, most = (int(u[k].rstrip("M")) if u[k].endswith("M") else int(u[k].rstrip("G")) * 1024
                  for k in ("MemoryHigh", "MemoryMax"))
    assert 0 < high < most


TOKEN = re.compile(r'\s*([A-Za-z_]+(?:\{[^}]+\})?)\s*(==|!=|\+=|-=|:=|=)\s*"([^"]*)"\s*(,|$)')
MATCH_KEYS = {"ACTION", "SUBSYSTEM", "SUBSYSTEMS", "KERNEL", "KERNELS", "DRIVERS", "ATTR", "ATTRS",
              "ENV", "TAG"}
ASSIGN_KEYS = {"SYMLINK", "GROUP", "MODE", "OWNER", "TAG", "NAME", "ENV", "RUN"}


def parse_rules(text):
    rules = []
    for number, line in enumerate(text.splitlines(), 1):
        if not line.strip() or line.lstrip().startswith("#"):
            continue
        pos, tokens = 0, []
        while pos < len(line):
            m = TOKEN.match(line, pos)
            assert m, f"{RULES}:{number}: cannot parse at column {pos + 1}: {line[pos:]!r}"
            key, op, value, _ = m.groups()
            base = key.split("{")[0]
            if op in ("==", "!="):
                assert base in MATCH_KEYS, f"{RULES}:{number}: {key} is not a match key"
            else:
                assert base in ASSIGN_KEYS, f"{RULES}:{number}: {key} cannot be assigned"
            tokens.append((key, op, value))
            pos = m.end()
        rules.append(tokens)
    return rules


def test_udev_rules():
    rules = parse_rules(RULES.read_text())
    assert len(rules) == 2
    slcan, gs_usb = (dict(((k, op), v) for k, op, v in r) for r in rules)
    assert slcan[("SUBSYSTEM", "==")] == "tty"
    assert slcan[("ATTRS{idVendor}", "==")] == "16d0" and slcan[("ATTRS{idProduct}", "==")] == "117e"
    assert slcan[("SYMLINK", "+=")] == "maggie-can"
    assert slcan[("GROUP", "=")] == "dialout" and slcan[("MODE", "=")] == "0660"
    assert slcan[("TAG", "+=")] == "systemd"
    assert gs_usb[("SUBSYSTEM", "==")] == "net"
    assert gs_usb[("ATTRS{idVendor}", "==")] == "1d50" and gs_usb[("ATTRS{idProduct}", "==")] == "606f"
    assert gs_usb[("NAME", "=")] == "maggiecan0"
    # the unit waits for the very device the slcan rule creates
    assert r"dev-maggie\x2dcan.device" in UNIT.read_text()


def test_networkd_file():
    n = unit_sections(NETWORK)
    assert n["Match"]["Name"] == "maggiecan0"
    assert n["CAN"]["BitRate"] == "1M" and n["CAN"]["RestartSec"].endswith("ms")


def test_example_configuration_loads():
    cfg = load_config(ROOT / "systemd" / "maggied.toml")
    assert cfg.hardware == "can" and cfg.bus["channel"] == "/dev/maggie-can"
    assert cfg.bus["interface"] == "slcan"


def test_the_example_dashboard_is_the_socket_the_nginx_site_fronts(tmp_path):
    """Uncommented, the example's dashboard and metrics listen where the shipped nginx site
    looks."""
    text = (ROOT / "systemd" / "maggied.toml").read_text()
    on = text
    for table in ("[maggied.dashboard]", "[maggied.metrics]"):
        on = on.replace(f"# {table}", table)
    on = on.replace('# address = "unix:', 'address = "unix:')
    assert on != text
    (tmp_path / "maggied.toml").write_text(on)
    cfg = load_config(tmp_path / "maggied.toml")
    assert cfg.dashboard is not None and cfg.dashboard.unix == Path("/run/maggie/dashboard.sock")
    assert cfg.metrics is not None and cfg.metrics.unix == Path("/run/maggie/metrics.sock")
    site = (ROOT / "systemd" / "maggie-dashboard.nginx").read_text()
    assert "server unix:/run/maggie/dashboard.sock;" in site and "proxy_buffering off;" in site
    assert "server unix:/run/maggie/metrics.sock;" in site and "location = /metrics" in site
    assert "proxy_set_header X-Forwarded-Proto $scheme;" in site
    assert load_config(ROOT / "systemd" / "maggied.toml").dashboard is None     # off as shipped
