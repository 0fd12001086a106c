"""``maggie``: the command line of maggie-hw, one module per command (``add_to`` puts its
parser on the top parser, ``run`` runs it).

Sub-commands: ``simulate`` (the paper's experiment on the fast simulated lab), ``run``
(the same experiment through the whole robot stack on a CAN bus), ``hardware-sim`` (the
lab's emulated boards, as their own process), ``report``, ``plot`` and ``console`` (for
maggied), ``diagrams`` and ``scenario`` (check a scenario file). Errors of maggie-hw are
printed as one line on stderr with exit status 2; progress goes to stderr, results to stdout.
"""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Sequence

import shtab

from maggie_hw import __version__, logs
from maggie_hw.cli import (
    calibrate,
    console,
    diagrams,
    export,
    hardware_sim,
    plot,
    report,
    run,
    scenario,
    simulate,
    sweep,
    train,
)
from maggie_hw.errors import MaggieError

# in the order ``maggie --help`` lists them
COMMANDS = (simulate, train, run, hardware_sim, report, export, calibrate, plot, console, diagrams,
            sweep, scenario)
# commands with steps of their own, and the step a bare ``maggie sweep SPEC.toml`` or
# ``maggie scenario FILE`` means
DEFAULT_STEP = {"sweep": ("run", {"run", "report"}), "scenario": ("show", {"show", "generate"})}


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="maggie",
        description="Maggie's motivated decision system: learn, by Object Q-Learning, which skill "
                    "keeps the robot's wellbeing high.")
    parser.add_argument("--version", action="version", version=f"maggie-hw {__version__}")
    # e.g. source <(maggie --print-completion bash)
    shtab.add_argument_to(parser, ["--print-completion"],
                          help="print a shell completion script and exit")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    for command in COMMANDS:
        command.add_to(sub)
    return parser


EXIT_PIPE = 141                 # 128 + SIGPIPE: what a shell reports for coreutils in this case


def main(argv: Sequence[str] | None = None) -> int:
    """The ``maggie`` command. Output into a pipe whose reader is gone (``| head``) ends it
    quietly, as coreutils end, never with a traceback."""
    logs.setup("maggie")
    try:
        return _run(argv)
    except BrokenPipeError:
        _silence_stdout()
        return EXIT_PIPE


def with_default_step(argv: Sequence[str]) -> list[str]:
    """``argv`` with the default step put in where a command that has steps is given none."""
    out = list(argv)
    at = next((i for i, a in enumerate(out) if not a.startswith("-")), None)
    if at is None or at > 0 and out[at - 1] == "--print-completion" or out[at] not in DEFAULT_STEP:
        return out
    default, steps = DEFAULT_STEP[out[at]]
    following = out[at + 1] if at + 1 < len(out) else None
    if following not in steps and following not in ("-h", "--help"):
        out.insert(at + 1, default)
    return out


def _run(argv: Sequence[str] | None) -> int:
    parser = build_parser()
    args = parser.parse_args(with_default_step(sys.argv[1:] if argv is None else argv))
    try:
        return args.func(args)
    except MaggieError as exc:
        print(f"maggie: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("maggie: interrupted", file=sys.stderr)
        return 130


def _silence_stdout() -> None:
    """What is still buffered for the closed pipe goes nowhere: Python's flush at exit would
    otherwise fail again and say so on stderr (the recipe of Python's signal docs)."""
    if sys.stdout is sys.__stdout__ and sys.stdout is not None:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        os.close(devnull)

