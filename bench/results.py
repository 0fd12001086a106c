"""The simulator's figures in the README and docs/, printed afresh into the documents.

    python bench/results.py            # the fast tables (seconds), written in place
    python bench/results.py --all      # ... and the slow ones (96 robot-hours of exploring)
    python bench/results.py --check    # exit 1 if a fast table differs from what is committed
    python bench/results.py --only NAME   # one block

Each figure is a block of a document between ``<!-- results:NAME -->`` and
``<!-- /results:NAME -->``: the command, then what it prints. The simulator repeats bit for
bit, so a block is exactly what its command prints today — but for the wall time on a
table's title line, which is this machine's, and which ``--check`` does not compare.
``make results`` runs the fast ones; ``tests/test_new_user.py`` checks them.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import re
import shlex
import sys
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


@dataclass(frozen=True)
class Block:
    name: str
    doc: str                    # relative to the repository
    command: str                # maggie command lines, as a user types them, one per line
    fast: bool = True
    scratch: bool = False       # run in a directory of its own (files they write and read; the
                                # repository's docs/, sweeps/ and tests/ seen there as from its root)


BLOCKS = (
    Block("table3", "docs/results.md", "maggie simulate --compare --seeds 20 --jobs 2"),
    Block("lab_real", "docs/results.md",
          "maggie simulate --scenario lab_real --prior lab --policy oql,model-based --seeds 20 --jobs 2",
          fast=False),
    Block("lab_real_first_hour", "docs/results.md",
          "maggie simulate --scenario lab_real --prior lab --policy oql,model-based --seeds 20 --jobs 2 "
          "--explore-hours 1 --exploit-hours 0"),
    Block("lab_real_96h", "docs/results.md",
          "maggie simulate --scenario lab_real --prior lab --policy model-based --explore-hours 96 "
          "--seeds 20 --jobs 2", fast=False),
    Block("many_objects", "docs/results.md",
          "maggie scenario generate --family distractors --count 10 -o lab_distractors_10.toml\n"
          "maggie scenario generate --family distractors --count 100 -o lab_distractors_100.toml\n"
          "maggie scenario generate --family docks --count 10 -o lab_docks_10.toml\n"
          "maggie simulate --scenario lab_distractors_10.toml --policy oql,flat,model-based --seeds 10 "
          "--jobs 2\n"
          "maggie simulate --scenario lab_distractors_100.toml --policy oql,flat,model-based --seeds 10 "
          "--jobs 2\n"
          "maggie simulate --scenario lab_docks_10.toml --policy oql,flat,model-based --seeds 10 --jobs 2",
          fast=False, scratch=True),
    Block("living_room", "docs/scenarios.md",
          "maggie scenario docs/examples/living_room.toml\n"
          "maggie run --scenario docs/examples/living_room.toml --lockstep --hours 0.25"),
    Block("lockstep_field", "docs/results.md",
          "maggie run --scenario lab_field --prior lab --policy model-based --lockstep --hours 1"),
    Block("best_fixed", "docs/results.md", "python bench/best_fixed.py", fast=False),
    Block("learning_curves", "docs/results.md",
          "maggie simulate --curve --policy oql,flat,model-based --seeds 20 --jobs 2 "
          "--plot docs/learning_curves.png", fast=False),
    Block("lab_grid", "docs/sweeps.md",
          "maggie sweep sweeps/lab_grid.toml -o lab_grid.csv --quiet\n"
          "maggie sweep report lab_grid.csv --plots docs/sweep", fast=False, scratch=True),
    Block("lab_search", "docs/sweeps.md",
          "maggie sweep sweeps/lab_search.toml -o lab_search.csv --storage lab_search.optuna.db --quiet",
          fast=False, scratch=True),
    Block("noise", "docs/results.md", "python bench/noise.py --seeds 10 --jobs 2", fast=False),
    Block("drift", "docs/results.md", "python bench/drift.py --seeds 20 --jobs 2", fast=False),
    Block("false_alarms", "docs/results.md", "python bench/false_alarms.py --seeds 10 --hours 50 --jobs 2",
          fast=False),
    Block("calibrate_field", "docs/results.md",
          "maggie simulate --scenario lab_field --policy oql --seeds 1 --explore-hours 6 --exploit-hours 0 "
          "--decision-log field.sqlite --quiet\n"
          "maggie calibrate field.sqlite --scenario lab -o calibrated.toml", scratch=True),
)
@dataclass(frozen=True)
class Row:
    world: str
    told: str
    explore: str
    command: str                # its --json's one policy gives the row's figures


@dataclass(frozen=True)
class Table:
    """A table of one policy's figures over several runs, each row its own command."""

    name: str
    doc: str
    rows: tuple[Row, ...]
    fast: bool = False


SIM = "maggie simulate --policy model-based --seeds 20 --jobs 2"
MODEL_BASED = Table("model_based", "docs/results.md", (
    Row("lab", "lab", "6 h", SIM),
    Row("lab", "`lab_wrong`", "1 h", f"{SIM} --prior lab_wrong --explore-hours 1"),
    Row("lab", "`lab_wrong`", "6 h", f"{SIM} --prior lab_wrong"),
    Row("`lab_elsewhere`", "lab", "1 h", f"{SIM} --scenario lab_elsewhere --prior lab --explore-hours 1"),
    Row("`lab_elsewhere`", "lab", "6 h", f"{SIM} --scenario lab_elsewhere --prior lab"),
    Row("lab", "lab", "96 h", f"{SIM} --explore-hours 96"),
    Row("`lab_real`", "lab", "6 h", f"{SIM} --scenario lab_real --prior lab"),
    Row("`lab_real`", "lab", "96 h", f"{SIM} --scenario lab_real --prior lab --explore-hours 96"),
    Row("`glass` (tests/scenarios)", "glass", "2 h", f"{SIM} --scenario tests/scenarios/glass.toml"),
))
# this machine's wall time on a title line: "... robot-hours in 6.4 s", a bench's "(241 s)"
WALL = re.compile(r"( robot-hours in |\()[0-9.,]+( s\)?)")


def table_text(table: Table) -> str:
    """The table, then the commands its rows are the figures of."""
    import json

    from maggie_hw.ui.tables import within

    lines = ["| world | learner told | explore | secure area % (explore) | secure area % (exploit) "
             "| depletions |", "|---|---|---|---:|---:|---:|"]
    for row in table.rows:
        out = json.loads(printed(row.command + " --json --quiet"))
        phases = out["results"][0]["phases"]
        cells = [within(phases[p]["secure_fraction"], phases[p]["secure_fraction_interval"], 100.0)
                 for p in ("explore", "exploit")]
        depletions = phases["exploit"]["depletions"]
        lines.append(f"| {row.world} | {row.told} | {row.explore} | {cells[0]} | {cells[1]} "
                     f"| {depletions:.2f} |")
    commands = "\n".join(f"$ {row.command}" for row in table.rows)
    return "\n".join(lines) + "\n\nCommands, in the order of the table (each with `--json`):\n\n```\n" \
        + commands + "\n```"


def printed(command: str) -> str:
    """What ``command`` prints on stdout: a maggie command run in this process, a bench script
    (``python bench/NAME.py ...``) in one of its own."""
    from maggie_hw.cli import main

    argv = shlex.split(command)
    if argv[0] == "python":
        import subprocess
        done = subprocess.run([sys.executable, *argv[1:]], cwd=ROOT, capture_output=True, text=True)
        if done.returncode != 0:
            raise SystemExit(f"{command}: exit status {done.returncode}: {done.stderr.strip()[-500:]}")
        return done.stdout
    out = io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(io.StringIO()):
        code = main(argv[1:])
    if code != 0:
        raise SystemExit(f"{command}: exit status {code}")
    return out.getvalue()


def block_text(block: Block | Table) -> str:
    """The block's commands, each followed by what it prints (in a directory of its own where
    the commands write and read files)."""
    if isinstance(block, Table):
        return table_text(block)
    with contextlib.ExitStack() as stack:
        if block.scratch:
            import os
            import tempfile
            here = os.getcwd()
            scratch = Path(stack.enter_context(tempfile.TemporaryDirectory()))
            for name in ("docs", "sweeps", "tests"):        # what its commands name, as from the root
                (scratch / name).symlink_to(ROOT / name)
            os.chdir(scratch)
            stack.callback(os.chdir, here)
        shown = []
        for command in block.command.splitlines():
            out = printed(command).rstrip()
            shown.append(f"$ {command}" + (f"\n{out}" if out else ""))
    return "```\n" + "\n".join(shown) + "\n```"


def markers(name: str) -> tuple[str, str]:
    return f"<!-- results:{name} -->\n", f"\n<!-- /results:{name} -->"


def committed(block: Block | Table) -> str:
    """The block as the document holds it."""
    text = (ROOT / block.doc).read_text()
    begin, end = markers(block.name)
    if begin not in text or end not in text:
        raise SystemExit(f"{block.doc}: no block {block.name!r} (expected {begin.strip()} ... {end.strip()})")
    return text.split(begin, 1)[1].split(end, 1)[0]


def write(block: Block | Table, new: str) -> None:
    path = ROOT / block.doc
    text = path.read_text()
    begin, end = markers(block.name)
    head, rest = text.split(begin, 1)
    _, tail = rest.split(end, 1)
    path.write_text(head + begin + new + end + tail)


def same_but_wall_time(a: str, b: str) -> bool:
    return WALL.sub(r"\1…\2", a) == WALL.sub(r"\1…\2", b)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--all", action="store_true", help="the slow tables too")
    ap.add_argument("--check", action="store_true", help="compare the fast tables, write nothing")
    ap.add_argument("--only", metavar="NAME", help="this block alone (fast or slow)")
    a = ap.parse_args()
    stale: list[Block | Table] = []
    for block in (*BLOCKS, MODEL_BASED):
        if a.only is not None and block.name != a.only:
            continue
        if not (block.fast or a.all or a.only):
            continue
        new = block_text(block)
        if a.check:
            if not same_but_wall_time(new, committed(block)):
                stale.append(block)
            continue
        committed(block)                       # the markers are there
        write(block, new)
        print(f"{block.doc}: {block.name} written", flush=True)
    for block in stale:
        print(f"{block.doc}: {block.name} is not what its commands print now (make results)",
              file=sys.stderr)
    return 1 if stale else 0


if __name__ == "__main__":
    raise SystemExit(main())
