"""A sweep's results as a person reads them: a table per setting, the metric over one key per
policy, and a heatmap over two keys (matplotlib PNGs)."""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from rich import box
from rich.table import Table as RichTable

from maggie_hw.sweep.summary import Setting, has_a_best, lower_is_better, marginal
from maggie_hw.ui.curves import ci_band
from maggie_hw.ui.tables import plus_minus, print_markdown


def metric_label(metric: str) -> str:
    phase, _, figure = metric.partition(".")
    unit = " (%)" if figure == "secure_fraction" else ""
    return f"{phase} {figure.replace('_', ' ')}{unit}"


def metric_bounds(metric: str) -> tuple[float | None, float | None]:
    """What the metric can be, as shown: a share 0..100 %, a count at least 0."""
    figure = metric.partition(".")[2]
    if figure == "secure_fraction":
        return 0.0, 100.0
    return (0.0, None) if figure in ("depletions", "decisions") else (None, None)


def metric_scale(metric: str) -> float:
    """Fractions are shown in per cent."""
    return 100.0 if metric.endswith(".secure_fraction") else 1.0


def _value(v: Any) -> str:
    """A key's value as a cell (floats to 4 digits: the table file keeps them exact)."""
    if v is None:
        return "(as written)"
    if isinstance(v, float):
        return f"{v:.4g}"
    return json.dumps(v)


def print_settings(all_settings: Sequence[Setting], keys: Sequence[str], metric: str, title: str) -> None:
    """One row per setting: its inputs, seeds, and the metric's mean ± 95 % CI; the best of each
    scenario and policy marked."""
    scale = metric_scale(metric)
    sign = -1.0 if lower_is_better(metric) else 1.0
    best: dict[tuple[str, ...], float] = {}
    for s in all_settings:
        line = (s.scenario, s.prior, s.policy)
        best[line] = max(best.get(line, -math.inf), sign * s.mean_ci[0])
    table = RichTable(box=box.MARKDOWN)
    many_worlds = len({(s.scenario, s.prior) for s in all_settings}) > 1
    if many_worlds:
        table.add_column("scenario")
    table.add_column("policy")
    for k in keys:
        table.add_column(k, justify="right")
    table.add_column("seeds", justify="right")
    table.add_column(metric_label(metric) + ", mean ± 95 % CI", justify="right")
    mark = ("best" if has_a_best(metric) else "highest")   # decisions, hours: no best of them
    table.add_column(f"{mark} per policy")
    for s in all_settings:
        mean, ci = s.mean_ci
        told = s.scenario if not s.prior else f"{s.scenario} told {s.prior}"
        cells = ([told] if many_worlds else []) + [s.policy, *(_value(v) for v in s.values),
                                                   str(len(s.by_seed)), plus_minus(mean, ci, scale, 1)]
        table.add_row(*cells, mark if sign * mean == best[(s.scenario, s.prior, s.policy)] else "")
    print_markdown(table, title)


def _lines(all_settings: Sequence[Setting]) -> dict[tuple[Any, ...], list[Setting]]:
    out: dict[tuple[Any, ...], list[Setting]] = {}
    for s in all_settings:
        out.setdefault(s.line, []).append(s)
    return out


def _line_name(line: tuple[Any, ...], lines: int, worlds: int) -> str:
    scenario, prior, policy, _ = line
    if worlds == 1:
        return policy
    return f"{policy}, {scenario}" + (f" told {prior}" if prior else "")


def _sorted_points(points: dict[str, Setting]) -> list[tuple[Any, Setting]]:
    items = [(json.loads(p)[0], s) for p, s in points.items()]
    numeric = all(isinstance(v, (int, float)) and not isinstance(v, bool) for v, _ in items)
    return sorted(items, key=lambda vs: vs[0] if numeric else json.dumps(vs[0]))


def plot_over_key(all_settings: Sequence[Setting], keys: Sequence[str], key: str, metric: str,
                  path: Path, others: Sequence[str]) -> Path:
    """The metric against one key, one line per policy (averaged over ``others``, the other keys
    varied), with its 95 % CI over seeds shaded."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    scale = metric_scale(metric)
    lines = _lines(all_settings)
    worlds = len({(s.scenario, s.prior) for s in all_settings})
    fig, ax = plt.subplots(figsize=(7, 4))
    numeric = True
    for line, group in lines.items():
        points = _sorted_points(marginal(group, keys, [key]))
        numeric = numeric and all(isinstance(v, (int, float)) and v is not None for v, _ in points)
        xs = [v if numeric else i for i, (v, _) in enumerate(points)]
        stats = [s.mean_ci for _, s in points]
        ys = [m * scale for m, _ in stats]
        cis = [0.0 if math.isnan(c) else c * scale for _, c in stats]
        drawn, = ax.plot(xs, ys, marker="o", label=_line_name(line, len(lines), worlds))
        low, high = metric_bounds(metric)
        ax.fill_between(xs, *ci_band(ys, cis, low, high), color=drawn.get_color(), alpha=0.15)
        if not numeric:
            ax.set_xticks(xs, [_value(v) for v, _ in points])
    ax.set_xlabel(key)
    ax.set_ylabel(metric_label(metric))
    over = f", mean over {', '.join(others)}" if others else ""
    ax.set_title(f"{metric_label(metric)} against {key}{over} (95 % CI over seeds shaded)", fontsize=9)
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best")
    return _save(fig, plt, path)


def plot_heatmap(all_settings: Sequence[Setting], keys: Sequence[str], x: str, y: str, metric: str,
                 path: Path, others: Sequence[str]) -> Path:
    """The metric over two keys, one panel per policy (averaged over ``others``), each cell
    annotated with its mean."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    scale = metric_scale(metric)
    lines = _lines(all_settings)
    worlds = len({(s.scenario, s.prior) for s in all_settings})
    xs = [v for v, _ in _sorted_points(marginal(list(all_settings), keys, [x]))]
    ys = [v for v, _ in _sorted_points(marginal(list(all_settings), keys, [y]))]
    fig, axes = plt.subplots(1, len(lines), figsize=(1.2 + 0.9 * len(xs) * len(lines) + 1.5 * len(lines),
                                                     1.6 + 0.6 * len(ys)), squeeze=False)
    grids = []
    for line, group in lines.items():
        cells = marginal(group, keys, [x, y])
        grid = np.full((len(ys), len(xs)), np.nan)
        for point, s in cells.items():
            vx, vy = json.loads(point)
            grid[ys.index(vy), xs.index(vx)] = s.mean_ci[0] * scale
        grids.append((line, grid))
    finite = [g[np.isfinite(g)] for _, g in grids]
    low = min(float(f.min()) for f in finite if f.size)
    high = max(float(f.max()) for f in finite if f.size)
    image = None
    for ax, (line, grid) in zip(axes[0], grids):
        image = ax.imshow(grid, origin="lower", aspect="auto", cmap="viridis", vmin=low, vmax=high)
        for (i, j), v in np.ndenumerate(grid):
            if np.isfinite(v):
                ax.text(j, i, f"{v:.1f}", ha="center", va="center", fontsize=8,
                        color="white" if v < (low + high) / 2 else "black")
        ax.set_xticks(range(len(xs)), [_value(v) for v in xs])
        ax.set_yticks(range(len(ys)), [_value(v) for v in ys])
        ax.set_xlabel(x)
        ax.set_ylabel(y)
        ax.set_title(_line_name(line, len(lines), worlds), fontsize=9)
    if image is not None:
        fig.colorbar(image, ax=list(axes[0]), label=metric_label(metric))
    over = f", mean over {', '.join(others)}" if others else ""
    seeds = max(len(s.by_seed) for s in all_settings)
    fig.suptitle(f"{metric_label(metric)}: mean over {seeds} seeds{over}", fontsize=9)
    return _save(fig, plt, path)


def _save(fig: Any, plt: Any, path: Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100, bbox_inches="tight")
    plt.close(fig)
    return path
