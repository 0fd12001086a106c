"""The options several commands share, their checks, and how a command shows its result."""

from __future__ import annotations

import argparse
from collections.abc import Callable
from pathlib import Path
from typing import Any

from maggie_hw.decision.policies import ALL_POLICIES
from maggie_hw.errors import ConfigError
from maggie_hw.ui.json_out import print_json


def _add_scenario(p: argparse.ArgumentParser) -> None:
    p.add_argument("--scenario", default="lab", metavar="NAME|FILE",
                   help="bundled scenario name or path to a scenario TOML file (default: lab)")


def _add_phases_and_output(p: argparse.ArgumentParser) -> None:
    """The options ``simulate`` and ``run`` share: phase lengths, JSON, progress."""
    p.add_argument("--hours", type=_non_negative, default=None,
                   help="robot hours of each phase (sets both of the next two)")
    p.add_argument("--explore-hours", type=_non_negative, default=None,
                   help="robot hours of the explore phase (default: the scenario's personality)")
    p.add_argument("--exploit-hours", type=_non_negative, default=None,
                   help="robot hours of the exploit phase (default: the scenario's personality)")
    p.add_argument("--json", action="store_true", help="print exactly one JSON object on stdout")
    p.add_argument("--quiet", action="store_true", help="no progress on stderr")


def add_force(p: argparse.ArgumentParser, what: str) -> None:
    p.add_argument("--force", action="store_true", help=f"replace {what} if it exists")


def refuse_to_overwrite(path: str | Path | None, force: bool, what: str, flag: str = "-o") -> None:
    """A file the command would write exists (a user's scenario under a tables file's name):
    refused before any work, unless ``--force``."""
    if path is not None and not force and Path(path).exists():
        raise ConfigError(f"{flag} {path}: exists ({what} would replace it): {flag} another name, "
                          "or --force to replace it")


def _positive_int(text: str) -> int:
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a whole number >= 1, got {text}")
    return value


def _positive_float(text: str) -> float:
    value = float(text)
    if not value > 0:
        raise argparse.ArgumentTypeError(f"expected a number > 0, got {text}")
    return value


def _time_scale(text: str) -> float:
    from maggie_hw.clock import time_scale_problem

    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    problem = time_scale_problem(value)
    if problem:
        raise argparse.ArgumentTypeError(problem)
    return value


def _phase_hours(args: argparse.Namespace) -> dict[str, float] | None:
    hours = {}
    for phase in ("explore", "exploit"):
        value = getattr(args, f"{phase}_hours")
        if value is None:
            value = args.hours
        if value is not None:
            hours[phase] = value
    return hours or None


def _non_negative(text: str) -> float:
    value = float(text)
    if not value >= 0:
        raise argparse.ArgumentTypeError(f"expected a number >= 0, got {text}")
    return value


def _policy_list(text: str) -> list[str]:
    names = [x.strip() for x in text.split(",") if x.strip()]
    unknown = [n for n in names if n not in ALL_POLICIES]
    if not names or unknown:
        raise argparse.ArgumentTypeError(f"unknown policy {', '.join(unknown) or text!r} "
                                         f"(choose from {', '.join(ALL_POLICIES)})")
    return names


def _hours_list(text: str) -> list[float]:
    try:
        values = [float(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected hours like 0.5,1,6, got {text!r}") from None
    if not values or any(not v > 0 for v in values):
        raise argparse.ArgumentTypeError(f"expected positive hours like 0.5,1,6, got {text!r}")
    return values



def log_scenario_name(given: str | None, named: str | None, where: str) -> str:
    """The scenario a command reading a log uses: ``--scenario`` if given, else the one the
    log names — which must then be bundled (its file is only on the robot that ran it)."""
    from maggie_hw.errors import ConfigError
    from maggie_hw.scenario import bundled_scenarios

    if given is not None:
        return given
    name = named or "lab"
    if name not in bundled_scenarios():
        raise ConfigError(f"{where}: a log of scenario {name!r}, which is not bundled: give "
                          "the scenario file the robot ran with --scenario")
    return name


def show(out: Any, as_json: bool, table: Callable[[], None]) -> int:
    """A command's result on stdout: strict JSON for another program (``--json``), or what
    ``table`` prints for a person. The command's exit status: 0."""
    if as_json:
        print_json(out)
    else:
        table()
    return 0
