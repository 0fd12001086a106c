"""``maggie report``: Table 3 from a decision log."""

from __future__ import annotations

import argparse

from maggie_hw.cli.options import show
from maggie_hw.errors import ConfigError


def add_to(sub: argparse._SubParsersAction) -> None:
    rp = sub.add_parser("report", help="Table 3 from a decision log",
                        description="Sum a maggied decision log's exact per-step integrals per phase "
                                    "and print the Table-3 summary (mean Wb, secure-area time, "
                                    "depletions, decisions). A state directory (or its "
                                    "decisions.sqlite) is read with its rotated logs.")
    rp.add_argument("log", nargs="+", help="decision logs or maggied state directories (read as one)")
    rp.add_argument("--json", action="store_true", help="print exactly one JSON object")
    rp.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from maggie_hw.service.readers.log_set import LogSet
    from maggie_hw.service.readers.report import report_from_log
    from maggie_hw.ui.tables import print_phase_table

    with LogSet(args.log) as log:
        out = report_from_log(log)
    if not out["results"][0]["phases"]:
        raise ConfigError(f"{' '.join(args.log)}: no step in it yet (a robot that has not finished "
                          "a skill): nothing to report")
    title = f"{' '.join(args.log)}: scenario {out['scenario']}"
    return show(out, args.json, lambda: print_phase_table(out, title=title))

