"""``maggie console``: operate a running maggied through its control socket."""

from __future__ import annotations

import argparse
import os


def add_to(sub: argparse._SubParsersAction) -> None:
    co = sub.add_parser("console", help="operate a running maggied through its control socket",
                        description="Client of maggied's control socket. 'watch' is a live view of "
                                    "drives, motivations, object states, the current skill, Wb and "
                                    "the boards; 'dashboard-url' prints the address of the page "
                                    "maggied serves in a browser ([maggied.dashboard]), with a token.")
    co.add_argument("action", choices=("status", "watch", "phase", "estop", "release", "pause",
                                       "resume", "qtable", "save", "load", "dashboard-url"))
    co.add_argument("value", nargs="?", help="for 'phase': explore or exploit; for 'load': a tables "
                                             "file (maggie train), checked, journaled, then applied; "
                                             "for 'dashboard-url': operator (default) or viewer, "
                                             "whose token the address carries")
    co.add_argument("--socket", default=None,
                    help="control socket (default: $MAGGIE_SOCKET or /run/maggie/control.sock)")
    co.add_argument("--json", action="store_true", help="print the raw JSON reply")
    co.add_argument("--count", type=int, default=0, help="watch: stop after this many frames")
    co.add_argument("--interval", type=float, default=0.5, help="watch: seconds between frames")
    co.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:

    from maggie_hw.ui.console import run_console

    path = args.socket or os.environ.get("MAGGIE_SOCKET", "/run/maggie/control.sock")
    return run_console(path, args.action, args.value, as_json=args.json, count=args.count,
                       interval=args.interval)

