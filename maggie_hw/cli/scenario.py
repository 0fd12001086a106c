"""``maggie scenario``: validate and describe a scenario, or generate one."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import TYPE_CHECKING

from maggie_hw.cli.options import _positive_int, add_force, refuse_to_overwrite
from maggie_hw.errors import ConfigError

if TYPE_CHECKING:
    from maggie_hw.planning.estimates import Estimate
    from maggie_hw.scenario import Scenario
    from maggie_hw.scenario.model import Condition


def add_to(sub: argparse._SubParsersAction) -> None:
    sc = sub.add_parser("scenario", help="validate a scenario file and describe it, or generate one",
                        description="maggie scenario [NAME|FILE] ('maggie scenario show'): load and "
                                    "validate a scenario; print its objects, states and actions (exit "
                                    "status 2 with the file, key and line on error). maggie scenario "
                                    "generate: a family of scenarios as TOML.")
    steps = sc.add_subparsers(dest="scenario_command", required=True, metavar="show|generate")
    sh = steps.add_parser("show", help="validate a scenario and describe it (the default)",
                          description="Load and validate a scenario; print its objects, states and "
                                      "actions, drives, gauges and drifts.")
    sh.add_argument("file", nargs="?", default="lab", metavar="NAME|FILE",
                    help="a bundled scenario's name or a scenario file (default: lab)")
    sh.set_defaults(func=run)
    ge = steps.add_parser("generate", help="the lab plus N objects, as scenario TOML",
                          description="The lab plus N lamps that matter to nothing (distractors), or "
                                      "N more docking stations that do (docks), as scenario TOML "
                                      "(stdout without -o).")
    ge.add_argument("--family", choices=("distractors", "docks"), required=True, help="what to add")
    ge.add_argument("--count", type=_positive_int, required=True, help="how many objects to add (1 or more)")
    ge.add_argument("-o", "--output", help="the file to write")
    add_force(ge, "the file")
    ge.set_defaults(func=generate)


def run(args: argparse.Namespace) -> int:
    from maggie_hw.scenario import load_scenario

    s = load_scenario(args.file)
    print(f"scenario {s.name}: {s.description}  (digest {s.digest[:12]})")
    for o in s.objects:
        print(f"  object {o.name}: states {', '.join(o.states)} (starts {o.states[o.initial]})")
        for g in o.actions:
            a = s.actions[g]
            v = a.variation
            varies = (f" ±{v.spread:.0%} ({v.law})" if v.spread else "") + \
                (f", fails by itself {v.failure_probability:.1%}" if v.failure_probability else "") + \
                (f" (shown after {v.failure_s:g} s)" if v.failure_probability and v.failure_s is not None
                 else "") + (f", its drain ±{v.rate_spread:.0%} from run to run" if v.rate_spread else "")
            target = "" if a.until is None else \
                f", until {s.levels[a.until.level].name} >= {a.until.at_least:g}"
            print(f"    action {a.name}: from {', '.join(o.states[x] for x in sorted(a.from_states))}, "
                  f"{a.duration_s:g} s{varies}{target}")
    print("  drives: " + ", ".join(f"{d.name} -> {s.motivations[d.motivation]}" for d in s.drives))
    for st in s.stimuli:
        print(f"  stimulus: {s.motivations[st.motivation]} + {st.value:g} while {_when(s, st.when)}")
    for e in s.events:
        to = ", ".join(f"{s.objects[t.obj].name} -> {s.objects[t.obj].states[t.to]}" for t in e.transitions)
        print(f"  event {e.name}: every {e.mean_s:g} s on average while {_when(s, e.while_)}: {to}")
    for lv in s.levels:
        r = lv.reading
        if r is not None:
            print(f"  level {lv.name}: read by a gauge every {r.period_s:g} s, noise {r.noise:g}"
                  + (f", in steps of {r.resolution:g}" if r.resolution else ""))
        if lv.fade_per_cycle:
            print(f"  level {lv.name}: loses {lv.fade_per_cycle:.3%} of its capacity per refill")
    base = {e.key: e.prior for e in _numbers(s)}
    for d in s.drift:
        changed = [k for k, v in ((e.key, e.prior) for e in _numbers(d.numbers)) if base.get(k) != v]
        print(f"  from hour {d.at_s / 3600:g}: {len(changed)} numbers change ({', '.join(changed)})")
    _print_wiring(s)
    return 0


def _print_wiring(s: Scenario) -> None:
    """How the boards carry it, or that they do not (it simulates only)."""
    from maggie_hw.wiring import Charge, Dance, GoTo, IrCode

    w = s.wiring
    if w is None:
        print("  wiring: none (it simulates; maggie run and maggied need a [wiring] section)")
        return
    print("  wiring: places " + (", ".join(f"{n} {k}" for n, k in w.places) or "none")
          + "; IR codes " + (", ".join(f"{n} {k}" for n, k in w.codes) or "none")
          + f"; music heard above {w.sound_threshold_db:g} dB"
          + (f"; the battery board reports {s.levels[w.battery].name}" if w.battery is not None else ""))
    skills = []
    for a, k in zip(s.actions, w.skills):
        if isinstance(k, GoTo | Charge):
            verb = "go to" if isinstance(k, GoTo) else "charge at"
            skills.append(f"{a.name} {verb} {w.place_name(k.place)}")
        elif isinstance(k, IrCode):
            skills.append(f"{a.name} IR {w.code_name(k.code)} (then {'heard' if k.heard_after else 'quiet'})")
        else:
            skills.append(f"{a.name} {'dance' if isinstance(k, Dance) else 'wait'}")
    print("  skills: " + ", ".join(skills))
    if w.gaps:
        print(f"  wiring incomplete ({len(w.gaps)} gaps: it simulates, the robot refuses it): {w.gaps[0]}")


def _when(s: Scenario, cond: Condition) -> str:
    """A condition in the scenario's words: ``music = listening``, ``dock = plugged or ...``."""
    terms = [f"{s.objects[o].name} = {' or '.join(s.objects[o].states[x] for x in sorted(allowed))}"
             for o, allowed in cond.terms]
    return " and ".join(terms) or "always"


def _numbers(s: Scenario) -> list[Estimate]:
    """Every number of ``s`` the estimator knows, as its prior."""
    from maggie_hw.planning.estimator import Estimator
    return Estimator(s, 0.0).fit([]).items


def generate(args: argparse.Namespace) -> int:
    from maggie_hw.scenario.families import generate
    from maggie_hw.storage import atomic_write_bytes

    refuse_to_overwrite(args.output, args.force, "the generated scenario")
    text = generate(args.family, args.count)
    if args.output:
        try:
            atomic_write_bytes(Path(args.output), text.encode())
        except OSError as exc:
            raise ConfigError(f"{args.output}: cannot write: {exc.strerror}") from None
        print(f"maggie scenario: wrote {args.output} (the lab and {args.count} {args.family})",
              file=sys.stderr)
    else:
        sys.stdout.write(text)
    return 0

