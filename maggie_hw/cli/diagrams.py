"""``maggie diagrams``: Mermaid diagrams of the state machines."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from maggie_hw.cli.options import _add_scenario, add_force, refuse_to_overwrite


def add_to(sub: argparse._SubParsersAction) -> None:
    dg = sub.add_parser("diagrams", help="write Mermaid diagrams of the state machines",
                        description="Draw the skill lifecycle and one machine per scenario object, "
                                    "from the machines the robot runs, as a Markdown page.")
    _add_scenario(dg)
    dg.add_argument("-o", "--output", help="file to write (default: stdout)")
    add_force(dg, "the file")
    dg.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:

    from maggie_hw.fsm.diagrams import machines_page
    from maggie_hw.scenario import load_scenario

    refuse_to_overwrite(args.output, args.force, "the diagrams page")
    page = machines_page(load_scenario(args.scenario))
    if args.output:
        Path(args.output).write_text(page, encoding="utf-8")
    else:
        sys.stdout.write(page)
    return 0

