"""Calibrate a scenario from the robot's own decision log: measure its numbers, keep its shape.

The scenario file is the designer's model of the world; the decision log is what the robot
lived (every step's object states, drives, levels and times, before and after). The
estimator of ``model-based`` (``planning.estimator``) measures from the log every number the
decision points can show, each with its count and a 95 % interval. A number measured well
enough — at least ``min_count`` measurements, and an interval either no wider than
``max_spread`` of its value on either side or excluding the prior's value — replaces the
prior's in a copy of the prior's TOML; every other number is kept, with the reason (a
charge's drive to the dock, say, whose drain and length the decision points see only
together). The copy keeps the prior's structure (objects,
states, actions, wiring) and is validated before it is written.
"""

from __future__ import annotations

import contextlib
import math
import re
import tomllib
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import tomli_w

from maggie_hw.decision.observation import Experience, Observation
from maggie_hw.errors import ConfigError
from maggie_hw.planning.estimates import Estimate
from maggie_hw.planning.estimator import Estimator
from maggie_hw.robot.event_excess import EventExcess
from maggie_hw.scenario import parse_scenario
from maggie_hw.scenario.model import Scenario
from maggie_hw.service.readers.log_set import LogSet
from maggie_hw.storage import atomic_write_bytes
from maggie_hw.vocabulary import LEARNED_FROM, REJECTED

MIN_COUNT = 5           # measurements a number needs before it replaces the prior's
MAX_SPREAD = 0.5        # ... and its 95 % interval within this fraction of its value
_PART = re.compile(r"([^.\[\]]+)|\[(\d+)\]")


@dataclass(frozen=True)
class Calibrated:
    estimate: Estimate
    used: bool              # the measured value replaced the prior's
    why: str                # why it was, or was not


def _states(scenario: Scenario, names: dict[str, str]) -> tuple[int, ...]:
    return tuple(o.states.index(names[o.name]) for o in scenario.objects)


def experience_of(rows: Iterable[dict[str, Any]], scenario: Scenario, source: str) -> list[Experience]:
    """The steps of a decision log the robot learned from, as the estimator's records (in
    log order): those that ran (succeeded or failed) as experience of the world, each
    following the previous when nothing else ran between them."""
    out: list[Experience] = []
    levels = [lv.name for lv in scenario.levels]
    follows = False
    for row in rows:
        if levels and not row.get("levels"):
            follows = False
            continue                       # a row of schema 1: no level readings
        if row["status"] not in LEARNED_FROM or not row.get("world", 1):
            follows = False                # rejected, canceled, or the robot's own failure
            continue
        try:
            action = scenario.action_index(row["action"])
            start = float(row["time_s"])
            before = Observation(_states(scenario, row["states"]),
                                 tuple(float(row["drives"][d.name]) for d in scenario.drives),
                                 start, tuple(float(row["levels"][n]) for n in levels))
            after = Observation(_states(scenario, row["states_after"]),
                                tuple(float(row["drives_after"][d.name]) for d in scenario.drives),
                                start + float(row["duration_s"]),
                                tuple(float(row["levels_after"][n]) for n in levels))
            readings = tuple((levels.index(name), start + float(dt), float(y))
                             for name, dt, y in row.get("readings", []))
            moves = None if row.get("moves") is None else tuple(
                (scenario.object_index(o), scenario.state_index(o, st), start + float(dt))
                for o, st, dt in row["moves"])
        except (KeyError, ValueError, TypeError) as exc:
            raise ConfigError(f"{source}: step {row.get('id', '?')} does not fit scenario "
                              f"{scenario.name!r} ({exc})") from None
        out.append(Experience(action, before, after, str(row["status"]), bool(row["depleted"]),
                              readings, follows, moves))
        follows = True
    return out


@dataclass
class LogRead:
    """What a calibration reads of decision logs: the experience records, and the moves the
    world made that the scenario says it cannot, counted by kind."""

    records: list[Experience]
    unexpected: list[dict[str, Any]]


def read_log(paths: str | Path | Sequence[str | Path], scenario: Scenario) -> LogRead:
    """The experience records of decision logs (a state directory's with its rotated ones),
    and their surprises."""
    given = [paths] if isinstance(paths, (str, Path)) else list(paths)
    seen: dict[tuple[str, ...], list[Any]] = {}
    excess = EventExcess(scenario)

    def counted(rows: Iterable[dict[str, Any]]) -> Iterator[dict[str, Any]]:
        for row in rows:
            for move in row.get("unexpected", []):
                kind = seen.setdefault(tuple(move), [0, row["time_s"]])
                kind[0] += 1
            with contextlib.suppress(KeyError, ValueError, TypeError):   # experience_of says which row
                lived(excess, scenario, row)
            yield row
    with LogSet(given) as log:     # any scenario of the same structure may be the prior: rows must fit it
        records = experience_of(counted(log.rows()), scenario, str(log.path))
    if not records:
        raise ConfigError(f"{' '.join(map(str, given))}: no step with level readings to calibrate "
                          "from (a log written before schema 2 has none)")
    return LogRead(records, [{"object": o, "from": a, "to": b, "during": d, "count": n, "first_s": t}
                             for (o, a, b, d), (n, t) in seen.items()] + excess.unexpected())


def lived(excess: EventExcess, scenario: Scenario, row: dict[str, Any]) -> None:
    """A decision-log row's stretch of robot time, for the events' statistics, as the robot
    fed its own (a log of a schema before 4 keeps no moves: nothing to count)."""
    if row.get("moves") is None:
        return
    start = float(row["time_s"])
    moves = [(scenario.object_index(o), scenario.state_index(o, st), start + float(dt))
             for o, st, dt in row["moves"]]
    action = None if row["status"] == REJECTED else scenario.action_index(row["action"])
    excess.lived(_states(scenario, row["states"]), action, start, start + float(row["duration_s"]),
                 moves, _states(scenario, row["states_after"]))


def judge(est: Estimate, min_count: int = MIN_COUNT, max_spread: float = MAX_SPREAD) -> Calibrated:
    if est.measured is None or est.count == 0:
        note = est.note or "not measured"
        return Calibrated(est, False, note if note.startswith("kept") else f"{note}: kept")
    if est.count < min_count:
        return Calibrated(est, False, f"{est.count} measurements (< {min_count}): kept")
    if est.note.startswith("the timed part"):
        return Calibrated(est, False, "its drive's drain and its length are not seen apart: kept")
    if est.ci is None:
        return Calibrated(est, False, "no interval: kept")
    lo, hi = est.ci
    half = (hi - lo) / 2
    counted = f"{est.count} measurements" + (f" ({est.note})" if est.note else "")
    if not lo <= est.prior <= hi:
        return Calibrated(est, True, f"{counted}; the prior is outside the interval")
    if half > max_spread * max(abs(est.measured), 1e-9):
        return Calibrated(est, False, f"{counted}; interval ±{half:.3g} wider than {max_spread:.0%} "
                                      "of it, and the prior within it: kept")
    return Calibrated(est, True, counted)


def changes_found(prior: Scenario, records: Sequence[Experience]) -> list[dict[str, Any]]:
    """The changes of the world's numbers the robot's own estimator finds over the records,
    estimating as the robot does (every ``replan_every`` of them): which number, when it was
    found, from when it is forgotten, and its value before and after (JSON-ready)."""
    est = Estimator(prior)
    every = prior.personality.model_based.replan_every
    for k, record in enumerate(records, 1):
        est.add(record)
        if k % every == 0 or k == len(records):
            est.estimates()
    return [{"key": c.key, "found_s": c.time_s, "since_s": c.since_s if math.isfinite(c.since_s) else None,
             "before": c.old[0], "after": c.recent[0]} for c in est.changes]


def calibrate(prior: Scenario, records: Sequence[Experience], min_count: int = MIN_COUNT,
              max_spread: float = MAX_SPREAD) -> list[Calibrated]:
    """Every number the estimator knows, judged. The prior counts for nothing here (strength
    0: a number derived from another, like a satisfaction time from the drive's growth, is
    derived from the measured one); what replaces a number is what was measured."""
    estimates = Estimator(prior, strength=0.0, horizon_h=0.0, memory_h=0.0).fit(records)   # the whole log
    return [judge(e, min_count, max_spread) for e in estimates.items]


def _set(raw: dict[str, Any], key: str, value: float) -> None:
    """Set ``key`` (``objects.player.actions.play.duration_s``, ``events[0].mean_s``) in the
    TOML tree ``raw``, making the tables on the way (a ``variation`` the prior had not)."""
    parts: list[str | int] = [m.group(1) if m.group(1) is not None else int(m.group(2))
                              for m in _PART.finditer(key)]
    node: Any = raw
    for part in parts[:-1]:
        node = node[part] if isinstance(part, int) else node.setdefault(part, {})
    node[parts[-1]] = value


def _rounded(x: float) -> float:
    return float(f"{x:.6g}")


def calibrated_toml(prior_text: str, prior: Scenario, results: Sequence[Calibrated],
                    name: str | None = None) -> str:
    """The prior's TOML with the numbers used replaced, checked by the loader."""
    raw = tomllib.loads(prior_text)
    for c in results:
        measured = c.estimate.measured
        if c.used and measured is not None and _rounded(measured) != _rounded(c.estimate.prior):
            _set(raw, c.estimate.key, _rounded(measured))
    raw.setdefault("scenario", {})["name"] = name or f"{prior.name}_calibrated"
    text = tomli_w.dumps(raw)
    parse_scenario(text, source="<calibrated>")          # valid, or an error naming the key
    return text


def write(path: Path, text: str) -> None:
    header = "# Calibrated by `maggie calibrate` from a decision log; every number not listed\n" \
             "# as measured is the prior's.\n"
    atomic_write_bytes(path, (header + text).encode())
