"""``maggie calibrate``: a scenario's numbers measured from a decision log."""

from __future__ import annotations

import argparse
from pathlib import Path

from maggie_hw.cli.options import _positive_float, _positive_int, add_force, refuse_to_overwrite, show


def add_to(sub: argparse._SubParsersAction) -> None:
    cal = sub.add_parser("calibrate", help="measure a scenario's numbers from a decision log",
                         description="Estimate, from a decision log (maggied's decisions.sqlite, or "
                                     "one written by 'maggie simulate/run --decision-log'), every "
                                     "number of the scenario the robot's decision points show — "
                                     "action durations, drive growth, level rates, event means — "
                                     "each with its count and 95 % interval, and write the prior "
                                     "scenario with the numbers measured well enough replaced "
                                     "(the rest kept, and why). Prints prior against measured.")
    cal.add_argument("log", nargs="+", help="decision logs or maggied state directories (read as one; a "
                                           "state directory with its rotated logs)")
    cal.add_argument("--scenario", metavar="NAME|FILE", default=None,
                     help="the prior: the scenario the robot ran (default: the log's, if bundled)")
    cal.add_argument("-o", "--output", metavar="FILE.toml", help="write the calibrated scenario here")
    add_force(cal, "the calibrated scenario's file")
    cal.add_argument("--name", help="the calibrated scenario's name (default: PRIOR_calibrated)")
    cal.add_argument("--min-count", type=_positive_int, default=5,
                     help="measurements a number needs to replace the prior's (default: 5)")
    cal.add_argument("--max-spread", type=_positive_float, default=0.5,
                     help="... with its 95 %% interval within this fraction of it (default: 0.5)")
    cal.add_argument("--json", action="store_true", help="print exactly one JSON object")
    cal.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:

    from maggie_hw.cli.options import log_scenario_name
    from maggie_hw.scenario import parse_scenario, scenario_text
    from maggie_hw.service.readers import calibrate as cal
    from maggie_hw.service.readers.log_set import LogSet
    from maggie_hw.ui.tables import print_calibration, print_changes, print_surprises

    refuse_to_overwrite(args.output, args.force, "the calibrated scenario")
    spec = args.scenario
    if spec is None:
        with LogSet(args.log, say=False) as log:
            spec = log_scenario_name(None, log.scenario, str(log.path))
    text, source = scenario_text(spec)
    prior = parse_scenario(text, source=source)
    read = cal.read_log(args.log, prior)
    records = read.records
    results = cal.calibrate(prior, records, args.min_count, args.max_spread)
    changes = cal.changes_found(prior, records)
    out = None
    if args.output:
        out = Path(args.output)
        cal.write(out, cal.calibrated_toml(text, prior, results, args.name))

    def table() -> None:
        print_calibration(results, f"{' '.join(args.log)}: {len(records)} steps, prior {prior.name}")
        used = sum(c.used for c in results)
        where = f"; wrote {out}" if out else " (-o FILE writes the calibrated scenario)"
        print(f"{used} of {len(results)} numbers measured well enough to replace the prior's{where}")
        print_surprises(read.unexpected, prior.name)
        print_changes(changes)
    return show({"log": args.log[0] if len(args.log) == 1 else args.log, "prior": prior.name,
                 "steps": len(records),
                    "output": str(out) if out else None,
                    "numbers": [{"key": c.estimate.key, "unit": c.estimate.unit, "prior": c.estimate.prior,
                                 "measured": c.estimate.measured, "ci95": c.estimate.ci,
                                 "count": c.estimate.count, "used": c.used, "why": c.why}
                                for c in results],
                 "unexpected": read.unexpected, "changes": changes}, args.json, table)

