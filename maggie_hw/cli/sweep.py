"""``maggie sweep``: many settings x seeds, a search, and the report of a results table."""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from maggie_hw.cli.options import _positive_int
from maggie_hw.errors import ConfigError


def add_to(sub: argparse._SubParsersAction) -> None:
    sw = sub.add_parser(
        "sweep", help="run many personalities x scenarios x seeds, on every core or a Ray cluster",
        description="'maggie sweep SPEC.toml' ('maggie sweep run SPEC.toml') runs every run of a "
                    "sweep spec (its [grid]: every combination of the values given for scenario "
                    "keys, for each scenario, policy and seed) or searches its [search] ranges with "
                    "Optuna for the setting that scores best on its metric, then judges the best on "
                    "held-out seeds against the scenario as written. Results go to one CSV table, a "
                    "run's rows written as it finishes: a sweep stopped at any moment resumes without "
                    "redoing a finished run. 'maggie sweep report RESULTS.csv' summarises a table "
                    "(mean ± 95 % CI over seeds per setting) and, with --plots, draws the metric over "
                    "each key and a heatmap over two. The spec's format: docs/sweeps.md.")
    steps = sw.add_subparsers(dest="sweep_command", required=True, metavar="run|report")
    ru = steps.add_parser("run", help="run or resume a sweep spec (the default: maggie sweep SPEC.toml)",
                          description="Run, or resume, every run of a sweep spec.")
    ru.add_argument("spec", metavar="SPEC.toml", help="the sweep spec")
    ru.add_argument("-o", "--output", metavar="RESULTS.csv",
                    help="the results table to write or resume (default: next to the spec, "
                         "SPEC.results.csv)")
    where = ru.add_mutually_exclusive_group()
    where.add_argument("--jobs", type=_positive_int, default=None,
                       help="local worker processes (default: every core here; the rows do not "
                            "depend on it)")
    where.add_argument("--ray", metavar="auto|local|ADDRESS",
                       help="run as Ray tasks: 'auto' joins the cluster this machine knows of (else "
                            "starts one here), 'local' starts one here, or a cluster's address "
                            "(needs the 'ray' extra)")
    ru.add_argument("--storage", metavar="FILE.db",
                    help="with [search]: the Optuna study's SQLite storage (default: SPEC.optuna.db)")
    ru.add_argument("--quiet", action="store_true", help="no progress on stderr")
    ru.set_defaults(func=run)
    rp = steps.add_parser("report", help="mean ± 95 %% CI per setting of a results table, and plots",
                          description="Summarise a results table: mean ± 95 % CI over seeds per "
                                      "setting, best first; with --plots, the metric over each key "
                                      "and a heatmap over two.")
    rp.add_argument("table", metavar="RESULTS.csv", help="the results table")
    rp.add_argument("--metric", default=None, metavar="PHASE.FIGURE",
                    help="what to summarise (default: exploit.secure_fraction; figures: "
                         "secure_fraction, wellbeing_mean, depletions, decisions)")
    rp.add_argument("--plots", metavar="DIR", help="write the PNGs into DIR")
    rp.add_argument("--heatmap", metavar="KEY,KEY", help="the two keys of the heatmap "
                                                         "(default: the first two that vary)")
    rp.add_argument("--top", type=_positive_int, default=None, help="only the N best settings")
    rp.set_defaults(func=report)


def run(args: argparse.Namespace) -> int:
    from maggie_hw.runs.many import default_jobs
    from maggie_hw.sweep.backends import Backend, LocalBackend, RayBackend
    from maggie_hw.sweep.execute import execute
    from maggie_hw.sweep.search import complete_trials, open_study, run_search, search_runs
    from maggie_hw.sweep.spec import load_spec
    from maggie_hw.sweep.table import ResultsTable
    from maggie_hw.ui.progress import RunProgress

    spec_path = Path(args.spec)
    spec = load_spec(spec_path)
    output = Path(args.output) if args.output else spec_path.with_suffix(".results.csv")
    if spec.search is None and args.storage:
        raise ConfigError("--storage is the study's: it goes with a spec that has a [search]")
    start = time.perf_counter()
    # the backend first: a cluster that cannot be reached leaves no results file behind
    backend: Backend = RayBackend(args.ray) if args.ray else LocalBackend(args.jobs or default_jobs())
    with backend, ResultsTable(output, spec.keys) as table:
        if table.repaired:
            print(f"maggie sweep: {output}: cut off a run torn by a stop ({table.repaired} bytes)",
                  file=sys.stderr)
        for why in table.rejected:
            print(f"maggie sweep: {why}: not used; the run is done again", file=sys.stderr)
        where = f"{backend.workers} {backend.name} worker{'s' if backend.workers > 1 else ''}"
        if spec.search is None:
            tasks = spec.tasks()
            already = sum(t.run_id in table.done for t in {t.run_id: t for t in tasks}.values())
            total = len({t.run_id for t in tasks})
            print(f"maggie sweep: {spec.name}: {total} runs ({already} done before), on {where}, "
                  f"into {output}", file=sys.stderr)
            with RunProgress(total, enabled=not args.quiet, done=already, rate=True) as progress:
                execute(tasks, table, backend,
                        lambda t, _: progress.advance(f"{t.policy} {t.world.name} seed {t.seed}"))
            print(f"maggie sweep: {total} runs in {output} ({total - already} run now, in "
                  f"{time.perf_counter() - start:.1f} s); summary: maggie sweep report {output}",
                  file=sys.stderr)
            return 0
        storage = Path(args.storage) if args.storage else spec_path.with_suffix(".optuna.db")
        print(f"maggie sweep: {spec.name}: searching {', '.join(spec.keys)} for the best "
              f"{spec.search.metric} ({spec.search.trials} trials of {len(spec.seeds)} seeds), "
              f"on {where}; study in {storage}, runs in {output}", file=sys.stderr)
        done = complete_trials(open_study(spec, storage))
        with RunProgress(search_runs(spec, done), enabled=not args.quiet, rate=True) as progress:
            from maggie_hw.ui.sweep_report import metric_label, metric_scale
            scale, label = metric_scale(spec.search.metric), metric_label(spec.search.metric)

            def trial_done(number: int, params: dict, value: float, best: float) -> None:
                # in the summary's own units (a share in per cent, as the tables show it)
                progress.note(f"maggie sweep: trial {number}: {label} {value * scale:.2f} "
                              f"(best so far {best * scale:.2f})")
            result = run_search(spec, table, backend, storage,
                                lambda t, _: progress.advance(f"{t.policy} seed {t.seed}"),
                                trial_done)
    _print_search(spec, result)
    return 0


def _print_search(spec, result) -> None:
    import tomli_w

    from maggie_hw.loop.stats import mean_ci95
    from maggie_hw.sweep.spec import nest
    from maggie_hw.ui.sweep_report import metric_label, metric_scale
    from maggie_hw.ui.tables import plus_minus

    assert spec.search is not None
    metric = spec.search.metric
    scale = metric_scale(metric)
    print(f"{spec.name}: best of {result.trials} trials, {metric_label(metric)} "
          f"{result.best_value * scale:.2f} on the {len(spec.seeds)} tuning seeds")
    print(f"on {len(spec.search.holdout_seeds)} held-out seeds (mean ± 95 % CI):")
    # the same seeds (and scenarios, policies) in the same order: the difference is paired
    paired = [b - d for b, d in zip(result.best_holdout, result.default_holdout)]
    for name, values in (("as written", result.default_holdout), ("best found", result.best_holdout),
                         ("difference", paired)):
        mean, ci = mean_ci95(values)
        sign = "+" if name == "difference" and mean >= 0 else ""
        print(f"  {name:<11} {sign}{plus_minus(mean, ci, scale, 2)}"
              + (" (best minus as written, paired by seed)" if name == "difference" else ""))
    print("the best setting found, as a scenario's tables:\n")
    sys.stdout.write(tomli_w.dumps(nest(result.best_params)))


def report(args: argparse.Namespace) -> int:
    from maggie_hw.sweep.spec import DEFAULT_METRIC
    from maggie_hw.sweep.summary import check_metric, lower_is_better, settings, varied
    from maggie_hw.sweep.table import read_table
    from maggie_hw.ui.sweep_report import plot_heatmap, plot_over_key, print_settings

    metric = args.metric or DEFAULT_METRIC
    check_metric(metric)
    table = read_table(args.table)
    for why in table.rejected:
        print(f"maggie sweep report: {why}: not used (run the sweep again to redo it)", file=sys.stderr)
    found = settings(table, metric)
    if not found:
        raise ConfigError(f"{args.table}: no finished run yet")
    keys = varied(table, found)
    shown = found
    if args.top:
        sign = -1.0 if lower_is_better(metric) else 1.0
        shown = sorted(found, key=lambda s: -sign * s.mean_ci[0])[:args.top]
    runs = len({r["run_id"] for r in table.rows})
    print_settings(shown, table.keys, metric, f"{args.table}: {runs} runs, {len(found)} settings")
    if args.plots:
        heat = args.heatmap.split(",") if args.heatmap else keys[:2]
        unknown = [k for k in heat if k not in table.keys]
        if unknown or len(heat) != 2 or heat[0] == heat[1]:
            raise ConfigError(f"--heatmap: expected two different keys of the table "
                              f"({', '.join(table.keys) or 'it varies none'}), got {args.heatmap!r}")
        plots = Path(args.plots)
        written = []
        for k in keys:
            written.append(plot_over_key(found, table.keys, k, metric, plots / f"{_slug(k)}.png",
                                         [o for o in keys if o != k]))
        if len(keys) >= 2 or args.heatmap:
            written.append(plot_heatmap(found, table.keys, heat[0], heat[1], metric,
                                        plots / f"heatmap_{_slug(heat[0])}_{_slug(heat[1])}.png",
                                        [o for o in keys if o not in heat]))
        for w in written:
            print(f"maggie sweep report: wrote {w}", file=sys.stderr)
    return 0


def _slug(key: str) -> str:
    return "".join(c if c.isalnum() else "_" for c in key)

