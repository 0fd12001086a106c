"""The service's configuration file (TOML), validated with the scenario loader's care.

    [maggied]
    scenario = "lab"                  # bundled name or path
    policy = "oql"                    # oql, flat or no-collateral
    hardware = "can"                  # can: the bus below; sim: emulated boards in-process
    state_dir = "/var/lib/maggie"     # journal, snapshot, decision log
    socket = "/run/maggie/control.sock"
    time_scale = 1.0                  # robot seconds per wall second (sim hardware only)
    snapshot_every = 100              # updates between snapshots
    seed = 0
    auto_exploit = true               # switch to exploit after the explore hours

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

import os
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from maggie_hw.errors import ConfigError

POLICIES = ("oql", "flat", "no-collateral")
HARDWARE = ("can", "sim")


@dataclass
class ServiceConfig:
    source: str = "<defaults>"
    scenario: str = "lab"
    policy: str = "oql"
    hardware: str = "can"
    state_dir: Path = field(default_factory=lambda: Path(os.environ.get("STATE_DIRECTORY", "/var/lib/maggie")))
    socket: Path = field(default_factory=lambda: Path(os.environ.get("RUNTIME_DIRECTORY", "/run/maggie"))
                         / "control.sock")
    time_scale: float = 1.0
    snapshot_every: int = 100
    seed: int = 0
    auto_exploit: bool = True
    bus: dict[str, Any] = field(default_factory=dict)
    personality: dict[str, Any] = field(default_factory=dict)


def _fail(source: str, key: str, message: str) -> ConfigError:
    return ConfigError(f"{source}: {key}: {message}")


def load_config(path: str | Path | None) -> ServiceConfig:
    if path is None:
        return ServiceConfig()
    path = Path(path)
    src = str(path)
    try:
        raw = tomllib.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ConfigError(f"{src}: no such configuration file") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{src}: not valid TOML: {exc}") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{src}: cannot read: {exc}") from None
    for key in raw:
        if key not in ("maggied", "personality"):
            raise _fail(src, key, "unknown table (expected [maggied] and optionally [personality])")
    m = raw.get("maggied", {})
    if not isinstance(m, dict):
        raise _fail(src, "maggied", "expected a table")
    cfg = ServiceConfig(source=src)
    base = path.parent
    allowed = {"scenario", "policy", "hardware", "state_dir", "socket", "time_scale",
               "snapshot_every", "seed", "auto_exploit", "bus"}
    for key, value in m.items():
        full = f"maggied.{key}"
        if key not in allowed:
            raise _fail(src, full, "unknown key (expected one of " + ", ".join(sorted(allowed)) + ")")
        if key in ("scenario",):
            if not isinstance(value, str):
                raise _fail(src, full, f"expected a string, got {value!r}")
            cfg.scenario = value if not value.endswith(".toml") else str(base / value)
        elif key == "policy":
            if value not in POLICIES:
                raise _fail(src, full, f"expected one of {', '.join(POLICIES)}, got {value!r}")
            cfg.policy = value
        elif key == "hardware":
            if value not in HARDWARE:
                raise _fail(src, full, f"expected one of {', '.join(HARDWARE)}, got {value!r}")
            cfg.hardware = value
        elif key in ("state_dir", "socket"):
            if not isinstance(value, str) or not value:
                raise _fail(src, full, f"expected a path, got {value!r}")
            setattr(cfg, key, base / value)
        elif key == "time_scale":
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not value > 0:
                raise _fail(src, full, f"expected a number > 0, got {value!r}")
            cfg.time_scale = float(value)
        elif key in ("snapshot_every", "seed"):
            if isinstance(value, bool) or not isinstance(value, int) or value < 0:
                raise _fail(src, full, f"expected a whole number >= 0, got {value!r}")
            setattr(cfg, key, value)
        elif key == "auto_exploit":
            if not isinstance(value, bool):
                raise _fail(src, full, f"expected true or false, got {value!r}")
            cfg.auto_exploit = value
        elif key == "bus":
            if not isinstance(value, dict):
                raise _fail(src, full, "expected a table of can.Bus keyword arguments")
            cfg.bus = dict(value)
    p = raw.get("personality", {})
    if not isinstance(p, dict):
        raise _fail(src, "personality", "expected a table")
    cfg.personality = p
    return cfg
