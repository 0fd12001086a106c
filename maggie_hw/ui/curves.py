"""Learning curves: the exploit phase's secure time against the hours explored before it,
as a Markdown-compatible table (rich) and a PNG (matplotlib)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from rich import box
from rich.table import Table

from maggie_hw.ui.tables import print_markdown, within


def curve_table(curves: dict[str, Any]) -> Table:
    hours = [p["explore_hours"] for p in curves["curves"][0]["points"]]
    table = Table(box=box.MARKDOWN)
    table.add_column("policy")
    for h in hours:
        table.add_column(f"{h:g} h", justify="right")
    for c in curves["curves"]:
        cells = []
        for p in c["points"]:
            text = within(p["secure_fraction"], p["secure_fraction_interval"], 100.0)
            if p["depletions"]:
                text += f" ({p['depletions']:.2f} dep.)"
            cells.append(text)
        table.add_row(c["policy"], *cells)
    return table


def print_curve_table(curves: dict[str, Any], title: str) -> None:
    print_markdown(curve_table(curves), title)


def plot_curves(curves: dict[str, Any], path: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import matplotlib.ticker

    fig, ax = plt.subplots(figsize=(7, 4))
    for c in curves["curves"]:
        xs = [p["explore_hours"] for p in c["points"]]
        ys = [100 * p["secure_fraction"] for p in c["points"]]
        bands = [[100 * v for v in (p["secure_fraction_interval"] or [p["secure_fraction"]] * 2)]
                 for p in c["points"]]
        line, = ax.plot(xs, ys, marker="o", label=c["policy"])
        ax.fill_between(xs, [b[0] for b in bands], [b[1] for b in bands], color=line.get_color(), alpha=0.15)
    ax.set_xscale("log")
    # the hours explored are the ticks, in plain numbers (a log axis otherwise labels 6×10⁻¹)
    hours = sorted({p["explore_hours"] for c in curves["curves"] for p in c["points"]})
    ax.set_xticks(hours, [f"{h:g}" for h in hours])
    ax.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
    ax.set_xlabel("robot hours explored before exploiting")
    ax.set_ylabel(f"secure area in the {curves['exploit_hours']:g} h exploit phase (%)")
    told = "" if curves["prior"] == curves["scenario"] else f", told {curves['prior']}"
    ax.set_title(f"Learning curves: world {curves['scenario']}{told}, {curves['seeds']} seeds "
                 "(95 % CI shaded)")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(loc="lower right")
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def ci_band(ys: list[float], cis: list[float], low: float | None = None,
            high: float | None = None) -> tuple[list[float], list[float]]:
    """The shaded 95 % interval around ``ys``, cut to what the figure can be (a share is
    between 0 and 100 %: an interval past it is the normal approximation's, not the data's)."""
    lo = [y - e if low is None else max(y - e, low) for y, e in zip(ys, cis)]
    hi = [y + e if high is None else min(y + e, high) for y, e in zip(ys, cis)]
    return lo, hi
