"""``maggie plot``: figures from a decision log."""

from __future__ import annotations

import argparse
from pathlib import Path

from maggie_hw.errors import ConfigError


def add_to(sub: argparse._SubParsersAction) -> None:
    pl = sub.add_parser("plot", help="figures from a decision log (PNG, matplotlib)",
                        description="Write the paper's Fig 4/5 (Q-values per object state for each "
                                    "dominant motivation), wellbeing over time with the secure area "
                                    "shaded, and drives over time.")
    pl.add_argument("log", nargs="+", help="decision logs or maggied state directories (read as one; "
                                          "a state directory with its rotated logs)")
    pl.add_argument("--scenario", metavar="NAME|FILE", default=None,
                    help="the log's scenario as a file, when it is not a bundled one (default: the "
                         "one the log names; another scenario is refused)")
    pl.add_argument("-o", "--out-dir", default="plots", help="directory for the PNG files")
    pl.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:

    from maggie_hw.cli.options import log_scenario_name
    from maggie_hw.scenario import load_scenario
    from maggie_hw.service.readers.log_set import LogSet
    from maggie_hw.service.readers.plots import plot_all

    with LogSet(args.log) as log:
        scenario = load_scenario(log_scenario_name(args.scenario, log.scenario, str(log.path)))
        if log.scenario and scenario.name != log.scenario:
            raise ConfigError(f"{log.path}: a log of scenario {log.scenario!r}, not of {scenario.name!r}: "
                              "leave --scenario out (or give the file of that scenario)")
        for path in plot_all(log, scenario, Path(args.out_dir)):
            print(path)
    return 0
