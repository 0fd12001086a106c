"""``maggie export``: a decision log or a frame log as MCAP."""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from maggie_hw.cli.options import add_force, refuse_to_overwrite, show
from maggie_hw.errors import ConfigError


def add_to(sub: argparse._SubParsersAction) -> None:
    ex = sub.add_parser("export", help="a decision log or a frame log as MCAP (Foxglove, PlotJuggler)",
                        description="Write a decision log (decisions.sqlite, or 'maggie simulate/run "
                                    "--decision-log') as MCAP: one typed JSON channel per part of a "
                                    "step (/maggie/step, /maggie/drives, /maggie/motivations, "
                                    "/maggie/states, /maggie/readings ...) at robot time, and "
                                    "model-based's plans with their estimates from the journal beside "
                                    "it. A frame log python-can reads (.asc, .blf, .log, .trc ...) "
                                    "becomes /can/frames and one decoded channel per DBC message. "
                                    "Each channel's clock is stated in the file's 'clocks' record.")
    ex.add_argument("source", nargs="+", help="decision logs or maggied state directories (read as one: "
                                              "a state directory with its rotated logs), or one "
                                              "python-can frame log")
    ex.add_argument("-o", "--out", help="the MCAP file (default: SOURCE with the suffix .mcap; for a "
                                        "state directory or several logs, decisions.mcap here)")
    add_force(ex, "the MCAP file")
    ex.add_argument("--json", action="store_true", help="print exactly one JSON object")
    ex.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from maggie_hw.service.readers.export import export

    sources = [Path(s) for s in args.source]
    one = sources[0]
    out = Path(args.out) if args.out else Path("decisions.mcap") if len(sources) > 1 or one.is_dir() \
        else one.with_suffix(".mcap")
    if out.suffix != ".mcap":
        raise ConfigError(f"-o {out}: an MCAP file's name ends in .mcap")
    if any(out.resolve() == s.resolve() for s in sources):
        raise ConfigError(f"-o {out}: is a source itself")
    refuse_to_overwrite(out, args.force, "the recording")
    start = time.perf_counter()

    def told(n: int) -> None:
        print(f"\rmaggie export: {n:,} read", end="", file=sys.stderr, flush=True)

    counts = export(sources, out, told if sys.stderr.isatty() else None)
    seconds = time.perf_counter() - start
    if sys.stderr.isatty():
        print(file=sys.stderr)
    size = out.stat().st_size

    def table() -> None:
        print(f"{out}: {sum(counts.values()):,} messages on {len(counts)} channels, "
              f"{size / 1e6:.2f} MB, in {seconds:.1f} s")
        for topic, n in counts.items():
            print(f"  {topic:<28} {n:>9,}")
    return show({"out": str(out), "bytes": size, "seconds": seconds, "channels": counts}, args.json, table)

