"""``maggie export``: a decision log, or a python-can frame log, as an MCAP file.

A decision log becomes one message per step on each of these channels, at the step's robot
time (every column of the log is a field of exactly one of them, so a row can be rebuilt
from its messages):

    /maggie/step          the step: time, phase, dominant motivation, action, outcome
                          (status, reason), reward, Wb before and after, its integral and
                          secure time, the update it caused
    /maggie/drives, /maggie/drives_after, /maggie/motivations, /maggie/levels,
    /maggie/levels_after, /maggie/states, /maggie/states_after
                          one object each, keyed by drive, motivation, level or object
    /maggie/readings      each reading the learner kept, at its own time: {step, level,
                          after_s, reading}
    /maggie/plans         model-based's plans, with the estimates each was made from, and
    /maggie/loads         the tables loaded — from the journal beside the log, when it is there

A frame log (any format python-can reads: .asc, .blf, .csv, .db, .log, .trc) becomes the
``/can/*`` channels of ``maggie_hw.assembly.mcap_log``. The file's ``clocks`` record says which
clock each channel's log time is.
"""

from __future__ import annotations

import sqlite3
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import can

from maggie_hw.assembly.mcap_log import CAN_CLOCK, CanFrames, JsonMcap
from maggie_hw.errors import ConfigError, MaggieError
from maggie_hw.service.readers.channels import ROBOT_CLOCK, mark_message, step_messages
from maggie_hw.service.readers.log_set import LogSet

FRAMES_EVERY = 10_000       # progress is told every this many frames

ReadCount = Callable[[int], None]


def is_decision_log(path: Path) -> bool:
    try:
        with open(path, "rb") as f:
            if f.read(16) != b"SQLite format 3\x00":
                return False
        db = sqlite3.connect(f"file:{path}?mode=ro", uri=True)
        try:
            return db.execute("SELECT 1 FROM sqlite_master WHERE name='steps'").fetchone() is not None
        finally:
            db.close()
    except (OSError, sqlite3.Error):
        return False


def export(sources: Sequence[Path], out: Path, progress: ReadCount | None = None) -> dict[str, int]:
    """Write ``sources`` to ``out`` as MCAP — decision logs and state directories (read as one
    set, ``log_set``), or one frame log; the messages on each channel. Nothing is left at
    ``out`` if it fails (written beside it, then renamed)."""
    logs = [s for s in sources if s.is_dir() or is_decision_log(s)]
    if logs and len(logs) < len(sources):
        frames = next(s for s in sources if s not in logs)
        raise ConfigError(f"{frames}: not a decision log; a frame log is exported alone")
    if not logs:
        if len(sources) > 1:
            raise ConfigError(f"{sources[1]}: one frame log at a time")
        if not sources[0].is_file():
            raise ConfigError(f"{sources[0]}: no such file")
    tmp = out.with_name(f".{out.name}.part")
    try:
        f = open(tmp, "wb")                                       # noqa: SIM115 (JsonMcap closes it)
    except OSError as exc:
        raise ConfigError(f"{out}: cannot write here: {exc.strerror}") from None
    try:
        if logs:
            with LogSet(logs) as log:
                mcap = JsonMcap(f, {"maggie": ROBOT_CLOCK}, {
                    "source": " ".join(map(str, log.paths)), "what": "decision log"})
                _steps(mcap, log, progress)
        else:
            mcap = JsonMcap(f, {"can": CAN_CLOCK}, {"source": str(sources[0]), "what": "frame log"})
            _frames(mcap, sources[0], progress)
        mcap.close()
        tmp.replace(out)
    except BaseException:
        f.close()
        tmp.unlink(missing_ok=True)
        raise
    return dict(mcap.counts)


def _steps(mcap: JsonMcap, log: LogSet, progress: ReadCount | None) -> None:
    schemas: dict[str, dict[str, Any]] = {}
    for n, row in enumerate(log.rows(), 1):
        for message in step_messages(row, schemas):
            mcap.write(*message)
        if progress is not None and n % 1000 == 0:
            progress(n)
    for e in log.marks():
        mcap.write(*mark_message(e))


def _frames(mcap: JsonMcap, source: Path, progress: ReadCount | None) -> None:
    try:
        reader = can.LogReader(str(source))
    except (ValueError, OSError, ImportError, NotImplementedError) as exc:
        raise ConfigError(f"{source}: neither a decision log nor a frame log python-can reads "
                          f"({exc})") from None
    frames = CanFrames(mcap)
    n = 0
    try:
        for n, msg in enumerate(reader, 1):
            frames.add(msg)
            if progress is not None and n % FRAMES_EVERY == 0:
                progress(n)
    except MaggieError:
        raise
    except Exception as exc:                      # a reader's own error on a line it cannot parse
        raise ConfigError(f"{source}: not readable as a frame log: {type(exc).__name__}: {exc}") from None
    finally:
        reader.stop()
    if n == 0 and source.stat().st_size > 0:
        raise ConfigError(f"{source}: no frame could be read from it (python-can's reader for "
                          f"{source.suffix} skips the lines it cannot parse)")
