"""``maggied``, the command: its options over the configuration file, SIGTERM and SIGINT as a
clean stop, and the exit status systemd acts on.

Exit status: 0 stopped when told; 2 a configuration or state problem that a restart cannot
fix (one line on stderr says which file and what); 75 (EX_TEMPFAIL) a condition that passes —
the hardware cannot be reached now, the disk holding the state is full, mounted read-only or
failing, a predecessor still holds the state's lock as it ends — the unit restarts on that,
never on 2.
"""

from __future__ import annotations

import argparse
import logging
import math
import signal
import sys
from collections.abc import Sequence
from pathlib import Path
from types import FrameType

from maggie_hw import __version__, logs
from maggie_hw.assembly.buses import bus_named
from maggie_hw.clock import time_scale_problem
from maggie_hw.errors import ConfigError, HardwareUnavailable, MaggieError, StateAccessError, StateFileError
from maggie_hw.service.config import load_config
from maggie_hw.service.daemon import Service

EXIT_USAGE = 2
EXIT_TEMPFAIL = 75           # sysexits.h EX_TEMPFAIL: try again later
logger = logging.getLogger("maggie_hw.service.maggied")     # __main__ when run with -m


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="maggied",
        description="Maggie's decision service: runs perceive -> select -> skill -> learn forever, "
                    "keeping every completed learning update on disk. Under systemd it notifies "
                    "READY, WATCHDOG and STATUS. SIGTERM stops it cleanly. Exit status: 0 stopped "
                    "when told, 2 a configuration or state problem (one line says which), 75 a "
                    "condition that passes (the unit restarts on it).",
        epilog="The configuration's keys, with their defaults: docs/service.md. An option given "
               "here overrides the configuration's key. Without --config and without "
               "/etc/maggie/maggied.toml, every key has its default: the real robot's CAN "
               "hardware (name the bus in [maggied.bus]), the state in $STATE_DIRECTORY or "
               "/var/lib/maggie. To try it here: maggied --hardware sim --time-scale 100 "
               "--state-dir ./state --socket ./maggied.sock")
    p.add_argument("--config", metavar="FILE",
                   help="TOML configuration (default: /etc/maggie/maggied.toml if it exists, else "
                        "none: every key its default)")
    p.add_argument("--hardware", choices=("can", "sim"),
                   help="sim: emulated boards in this process; can: the bus [maggied.bus] names "
                        "(default: the configuration's hardware, else can)")
    p.add_argument("--state-dir", metavar="DIR",
                   help="journal, snapshot and decision log directory (default: the configuration's "
                        "state_dir, else $STATE_DIRECTORY, else /var/lib/maggie)")
    p.add_argument("--socket", metavar="PATH",
                   help="control socket path (default: the configuration's socket, else "
                        "$RUNTIME_DIRECTORY/control.sock, else /run/maggie/control.sock)")
    p.add_argument("--time-scale", type=float, metavar="X",
                   help="robot seconds per wall second (sim only; > 0, at most 100000; default: "
                        "the configuration's time_scale, else 1)")
    p.add_argument("--fresh", action="store_true",
                   help="start learning from scratch: the existing state files are renamed aside")
    p.add_argument("--hours", type=float,
                   help="stop after this many robot hours from now, on a fresh or a resumed state "
                        "(default: never)")
    p.add_argument("--can-log", metavar="FILE",
                   help="log every frame on the robot's bus, both ways, at robot time (python-can's "
                        "formats by suffix, .asc .log .blf .csv, or .mcap), as `maggie run --can-log`")
    p.add_argument("--print-updates", action="store_true",
                   help="print 'durable N' on stdout once update N is on disk")
    p.add_argument("--version", action="version", version=f"maggied {__version__}")
    return p


def configured_by(source: str) -> str:
    return "no configuration file (--config FILE)" if source == "<defaults>" else source


def say_durable(update: int) -> None:
    """``--print-updates``: the command's own line on stdout, for a harness that kills it."""
    print(f"durable {update}", flush=True)


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logs.setup("maggied")
    try:
        path = args.config
        if path is None and Path("/etc/maggie/maggied.toml").exists():
            path = "/etc/maggie/maggied.toml"
        cfg = load_config(path)
        for key in ("hardware", "state_dir", "socket", "time_scale"):
            value = getattr(args, key)
            if value is not None:
                setattr(cfg, key, Path(value) if key in ("state_dir", "socket") else value)
        if args.time_scale is not None and (problem := time_scale_problem(args.time_scale)):
            raise ConfigError(f"--time-scale: {problem}")
        if args.hours is not None and not (args.hours > 0 and math.isfinite(args.hours)):
            raise ConfigError(f"--hours: expected a finite number > 0, got {args.hours!r}")
        if cfg.time_scale != 1.0 and cfg.hardware != "sim":
            raise ConfigError(f"{cfg.source}: time_scale {cfg.time_scale:g} needs the simulated "
                              "hardware; the real robot runs in real time")
        if cfg.hardware == "can" and not bus_named(cfg.bus):     # before anything is written
            raise ConfigError(f"{configured_by(cfg.source)}: no CAN bus is configured: name one "
                              "in [maggied.bus] (interface and channel, e.g. interface = "
                              "\"socketcan\", channel = \"can0\"), or in python-can's own "
                              "configuration (CAN_INTERFACE and CAN_CHANNEL, can.conf's [maggie]); "
                              "--hardware sim runs the emulated lab")
        service = Service(cfg, fresh=args.fresh, hours=args.hours,
                          on_durable=say_durable if args.print_updates else None, can_log=args.can_log)

        def on_term(signum: int, frame: FrameType | None) -> None:
            service.stop.set()
            if service.env is not None:
                service.env.request_cancel("service stopping")

        signal.signal(signal.SIGTERM, on_term)
        signal.signal(signal.SIGINT, on_term)
        return service.run()
    except StateFileError as exc:
        logger.error(f"error: {exc}\nnothing was overwritten; to start learning from "
                     "scratch run with --fresh (the old files are kept aside)")
        return EXIT_USAGE
    except HardwareUnavailable as exc:
        logger.error(f"error: {exc} (exit {EXIT_TEMPFAIL}: worth trying again)")
        return EXIT_TEMPFAIL
    except StateAccessError as exc:
        if not exc.temporary:
            logger.error(f"error: {exc}")
            return EXIT_USAGE
        why = "the disk is full; worth trying again once space is freed" if exc.disk_full else \
            ("a condition that passes (a read-only or failing disk, a predecessor still ending); "
             "worth trying again")
        logger.error(f"error: {exc} (exit {EXIT_TEMPFAIL}: {why})")
        return EXIT_TEMPFAIL
    except MaggieError as exc:
        logger.error(f"error: {exc}")
        return EXIT_USAGE


if __name__ == "__main__":
    sys.exit(main())
