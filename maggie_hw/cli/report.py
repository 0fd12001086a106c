"""``maggie report``: Table 3 from a decision log."""

from __future__ import annotations

import argparse

from maggie_hw.cli.options import show


def add_to(sub: argparse._SubParsersAction) -> None:
    rp = sub.add_parser("report", help="Table 3 from a decision log",
                        description="Sum a maggied decision log's exact per-step integrals per phase "
                                    "and print the Table-3 summary (mean Wb, secure-area time, "
                                    "depletions, decisions).")
    rp.add_argument("log", help="decisions.sqlite of a maggied state directory")
    rp.add_argument("--json", action="store_true", help="print exactly one JSON object")
    rp.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from maggie_hw.service.decision_log import DecisionLog
    from maggie_hw.service.report import report_from_log
    from maggie_hw.ui.tables import print_phase_table

    log = DecisionLog(args.log, create=False)
    try:
        out = report_from_log(log)
    finally:
        log.close()
    title = f"{args.log}: scenario {out['scenario']}"
    return show(out, args.json, lambda: print_phase_table(out, title=title))

