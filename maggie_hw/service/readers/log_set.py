"""Decision logs read as one: what ``report``, ``plot``, ``export`` and ``calibrate`` read.

A state directory keeps its decision log in pieces (``[maggied.retention]``): the live
``decisions.sqlite`` and the rotated ``decisions-NNNNNN.sqlite`` before it. Each command is
given logs and state directories:

- a state directory stands for every decision log in it, the rotated ones first;
- its live ``decisions.sqlite`` stands for the same set (it is "the robot's log": the
  rotated pieces beside it are its past), said on stderr when there are several;
- any other file is that log alone (``decisions-000003.sqlite``, ``maggie run --decision-log``'s);
- several of these are read in the robot-time order of their first steps.

A rotated piece of a state directory that does not read is skipped, and said: the rest are
read (the service sets such a piece aside at its next upkeep). The journal's plan and load
lines are read from every segment kept, the chain between them checked (``segments.walk``):
a segment missing, changed or with a line that does not read is said, never passed over.

The logs must be one robot's: the same scenario and policy. Each is opened read-only, so a
reader never writes the robot's log and may read it while the service writes it. Steps are
numbered over the set (a rotated log's successor numbers on from its last step).
"""

from __future__ import annotations

import logging
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

from maggie_hw.errors import ConfigError, StateFileError
from maggie_hw.service.state import segments
from maggie_hw.service.state.decision_log import DecisionLog
from maggie_hw.service.state.layout import DECISION_LOG
from maggie_hw.service.state.retention import rotated_logs

logger = logging.getLogger(__name__)


def _pieces(given: Path) -> tuple[list[Path], Path | None]:
    """The logs ``given`` stands for, and the state directory they are the set of (or None):
    a state directory's rotated pieces, then its live log."""
    if given.is_dir():
        live = given / DECISION_LOG
        found = [p for _, p in rotated_logs(given)] + ([live] if live.is_file() else [])
        if not found:
            raise ConfigError(f"{given}: a directory with no decision log in it (expected "
                              f"{DECISION_LOG} or decisions-NNNNNN.sqlite)")
        return found, given
    if given.name == DECISION_LOG and given.is_file():
        rotated = [p for _, p in rotated_logs(given.parent)]
        return [*rotated, given], given.parent
    if not given.exists():
        raise ConfigError(f"{given}: no such decision log or state directory")
    return [given], None


def skipped(why: str) -> None:
    logger.warning(f"skipped: {why}")


class LogSet:
    """Logs of one robot, read in order as one log."""

    def __init__(self, given: Sequence[str | Path], say: bool = True) -> None:
        paths: list[Path] = []
        dirs: list[Path] = []
        pieces: set[Path] = set()                # rotated pieces a state directory stands for
        for g in given:
            found, state_dir = _pieces(Path(g))
            paths += [p for p in found if p not in paths]
            if state_dir is not None:
                dirs.append(state_dir)
                pieces |= {p for p in found if p.name != DECISION_LOG}
        self._pieces = pieces
        self.logs = []
        for p in paths:
            try:
                self.logs.append(DecisionLog(p, create=False))
            except StateFileError as exc:
                if p not in pieces:
                    self.close()
                    raise
                skipped(f"{exc}")
        if not self.logs:
            raise StateFileError(f"{paths[-1]}: no decision log here reads")
        try:
            self._check_one_robot()
        except BaseException:
            self.close()
            raise
        self.logs.sort(key=lambda log: log.start_s())
        self.paths = [log.path for log in self.logs]
        self.state_dir = dirs[0] if len({d.resolve() for d in dirs}) == 1 else None
        if say and len(self.logs) > 1:
            logger.warning(f"reading {len(self.logs)} decision logs, {self.paths[0].name} to "
                           f"{self.paths[-1].name}")

    def _check_one_robot(self) -> None:
        first = self.logs[0]
        for log in self.logs[1:]:
            if (log.scenario, log.policy) != (first.scenario, first.policy):
                raise ConfigError(f"{log.path}: a log of scenario {log.scenario!r}, policy "
                                  f"{log.policy!r}; {first.path} is of {first.scenario!r}, "
                                  f"{first.policy!r}: not one robot's logs")

    @property
    def path(self) -> Path:
        """The last log (the live one, for a state directory)."""
        return self.logs[-1].path

    @property
    def scenario(self) -> str:
        return self.logs[0].scenario

    @property
    def policy(self) -> str:
        return self.logs[0].policy

    def rows(self) -> Iterator[dict[str, Any]]:
        for log in self.logs:
            if log.path not in self._pieces:
                yield from log.rows()
                continue
            try:
                yield from log.rows()
            except StateFileError as exc:       # a piece damaged past its first page
                skipped(f"{exc}; the rest of it")

    def acts(self) -> list[dict[str, Any]]:
        """The operator's acts the logs hold (e-stops, releases, pauses, switches of phase), in
        the order of the logs."""
        return [act for log in self.logs for act in log.acts()]

    def marks(self) -> list[dict[str, Any]]:
        """The plan and load lines of the journal beside the logs (every segment still kept),
        in order; none where the logs are not a state directory's."""
        if self.state_dir is None:
            return []
        marks, breaks = segments.walk(self.state_dir)
        for line in breaks:
            logger.warning(f"{line}")
        return marks

    def close(self) -> None:
        for log in self.logs:
            log.close()

    def __enter__(self) -> LogSet:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
