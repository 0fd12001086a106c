"""The Table-3 summary as a Markdown-compatible table (pasteable into the README)."""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

from rich import box
from rich.console import Console
from rich.table import Table


def plus_minus(value: float | None, ci: float | None, scale: float = 1.0, digits: int = 3) -> str:
    """``value ± ci`` (``ci`` None or nan: the value alone), both times ``scale``; a value that
    is not a number (a phase without a decision has no mean) is a dash."""
    if value is None or not math.isfinite(value):
        return "—"
    text = f"{value * scale:.{digits}f}"
    return text if ci is None or math.isnan(ci) else f"{text} ± {ci * scale:.{digits}f}"


def within(value: float | None, interval: Sequence[float] | None, scale: float = 1.0,
           digits: int = 1) -> str:
    """``value [low, high]`` (no interval: the value alone), times ``scale``; a dash for no
    number."""
    if value is None or not math.isfinite(value):
        return "—"
    text = f"{value * scale:.{digits}f}"
    if interval is None:
        return text
    return f"{text} [{interval[0] * scale:.{digits}f}, {interval[1] * scale:.{digits}f}]"


PIPE_WIDTH = 1000               # into a pipe or a file: lines as long as they are, never folded
FRACTION_NOTE = ("mean Wb ± its 95 % CI over runs (Student's t); secure area: the mean and its 95 % "
                 "interval [a bootstrap over runs, within 0..100 %]")


def phase_table(report: dict[str, Any]) -> Table:
    table = Table(box=box.MARKDOWN)
    for col in ("policy", "phase", "mean Wb", "secure area %", "depletions / run",
                "decisions / run", "hours"):
        table.add_column(col, justify="left" if col in ("policy", "phase") else "right")
    for result in report["results"]:
        for phase, m in result["phases"].items():
            table.add_row(result["policy"], phase, plus_minus(m["wellbeing_mean"], m["wellbeing_ci95"]),
                          within(m["secure_fraction"], m.get("secure_fraction_interval"), 100.0),
                          f"{m['depletions']:.2f}", f"{m['decisions']:.1f}", f"{m['hours']:.2f}")
    return table


def print_markdown(table: Table, title: str | None = None) -> None:
    """Print ``table`` as plain Markdown lines (rich pads a Markdown box with blank lines),
    each as long as it is: a cell folded onto a second line ("(0.05" / "dep.)") is no table."""
    console = Console(width=PIPE_WIDTH, highlight=False)
    with console.capture() as captured:
        console.print(table)
    if title:
        print(title)
    for line in captured.get().splitlines():
        if line.strip():
            print(line.rstrip())


def print_phase_table(report: dict[str, Any], title: str | None = None) -> None:
    print_markdown(phase_table(report), title)
    if report.get("seeds", 1) > 1:
        print(FRACTION_NOTE)


def print_surprises(unexpected: Sequence[dict[str, Any]], scenario: str) -> None:
    """The moves the world made that the scenario says it cannot, by kind (none: one line)."""
    if not unexpected:
        print(f"no move the world made is one scenario {scenario} says it cannot")
        return
    table = Table(box=box.MARKDOWN)
    for name in ("object", "from", "to", "during", "times", "first at robot-s"):
        table.add_column(name)
    for u in unexpected:
        table.add_row(u["object"], u["from"], u["to"], u["during"], str(u["count"]), f"{u['first_s']:.0f}")
    print_markdown(table, f"the world did what scenario {scenario} says it cannot")


def print_changes(changes: Sequence[dict[str, Any]]) -> None:
    """The changes of the world's numbers the robot's estimator finds (none: one line)."""
    if not changes:
        print("no change of the world's numbers found (as the robot's estimator tests them)")
        return
    table = Table(box=box.MARKDOWN)
    for name, justify in (("number", "left"), ("found at robot-s", "right"), ("forgotten before", "right"),
                          ("before", "right"), ("after", "right")):
        table.add_column(name, justify=justify)  # type: ignore[arg-type]
    for c in changes:
        since = "" if c["since_s"] is None else f"{c['since_s']:.0f}"
        world = c["key"] == "world"
        table.add_row(c["key"], f"{c['found_s']:.0f}", since, "" if world else f"{c['before']:.4g}",
                      "" if world else f"{c['after']:.4g}")
    print_markdown(table, "changes of the world's numbers found, as the robot's estimator tests them "
                          "(rates per second; 'world': several at once, the robot was moved)")


def print_calibration(results: Sequence[Any], title: str) -> None:
    """Prior against measured, one row per number (``service.readers.calibrate.Calibrated``)."""
    table = Table(box=box.MARKDOWN)
    for name, justify in (("number", "left"), ("unit", "left"), ("prior", "right"),
                          ("measured", "right"), ("95 % interval", "right"), ("n", "right"),
                          ("used", "left"), ("why", "right")):
        table.add_column(name, justify=justify)  # type: ignore[arg-type]
    reasons: dict[str, int] = {}                 # each reason once, below the table
    for c in results:
        e = c.estimate
        ci = f"{e.ci[0]:.4g} .. {e.ci[1]:.4g}" if e.ci else ""
        mark = reasons.setdefault(c.why, len(reasons) + 1) if c.why else None
        table.add_row(e.key, e.unit, f"{e.prior:.4g}", "" if e.measured is None else f"{e.measured:.4g}",
                      ci, str(e.count), "yes" if c.used else "no", "" if mark is None else f"({mark})")
    print_markdown(table, title)
    for why, mark in reasons.items():
        print(f"({mark}) {why}")
