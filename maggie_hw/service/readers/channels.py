"""The robot's channels as recordings and the live view show them: each ``/maggie/*``
channel's schema, and a decision-log row or a journal's plan and load lines as messages.

``maggie export`` writes them into an MCAP file; the doors process's Foxglove server
(``service.doors.foxglove_live``) sends the same messages live, so a recording and the
running robot open alike in Foxglove. Every column of the decision log is a field of
exactly one of them, so a row can be rebuilt from its messages.
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

from maggie_hw.assembly.mcap_log import at

ROBOT_CLOCK = ("log_time of /maggie/* is robot time: seconds since the robot's first start, over "
               "all the service's lives (the decision log's time_s), in ns; what came before robot "
               "time 0 (the gauge's last reading before the first skill) is at 0, its own time in "
               "the message (time_s)")
OBJECTS = ("drives", "drives_after", "motivations", "levels", "levels_after", "states", "states_after")
NUMBER, TEXT, COUNT = {"type": "number"}, {"type": "string"}, {"type": "integer"}
STEP_FIELDS = {
    "id": COUNT, "time_s": NUMBER, "duration_s": NUMBER, "phase": TEXT, "dominant": TEXT,
    "action": TEXT, "status": TEXT, "reason": TEXT, "reward": NUMBER, "wellbeing": NUMBER,
    "wellbeing_after": NUMBER, "wb_integral": NUMBER, "secure_s": NUMBER, "depleted": {"type": "boolean"},
    "world": COUNT, "update_index": {"type": ["integer", "null"]},
    "unexpected": {"type": "array", "items": {"type": "array", "items": TEXT},
                   "description": "[object, from, to, during]: moves the scenario says cannot happen"},
    "moves": {"type": ["array", "null"], "items": {"type": "array"},
              "description": "[object, state, s after the step's start]: each change seen"},
    "q_object": {"type": ["string", "null"]}, "q_inner": {"type": ["string", "null"]},
    "q_state": {"type": ["string", "null"]}, "q_after": {"type": ["number", "null"]},
}
STEP = {"title": "maggie_hw.Step", "type": "object", "properties": STEP_FIELDS}
READING = {"title": "maggie_hw.Reading", "type": "object", "properties": {
    "step": COUNT, "level": TEXT, "time_s": NUMBER, "after_s": NUMBER, "reading": NUMBER}}
ESTIMATE = {"type": "object", "properties": {
    "key": TEXT, "unit": TEXT, "prior": NUMBER, "value": NUMBER, "count": COUNT,
    "ci95": {"type": ["array", "null"], "items": NUMBER}}}
PLAN = {"title": "maggie_hw.Plan", "type": "object", "properties": {
    "version": COUNT, "at": COUNT, "made_from": COUNT, "seconds": NUMBER, "file": TEXT,
    "estimates": {"type": "array", "items": ESTIMATE}}}
LOAD = {"title": "maggie_hw.Load", "type": "object", "properties": {
    "at": COUNT, "file": TEXT, "source": TEXT, "sha256": TEXT}}

Message = tuple[str, dict[str, Any], int, dict[str, Any]]     # topic, schema, log time (ns), message


def step_messages(row: dict[str, Any], schemas: dict[str, dict[str, Any]]) -> Iterator[Message]:
    """One decision-log row as its /maggie/* messages, at robot time (``schemas``: each
    object channel's, made from its first row and kept there) — for a recording and for the
    live view alike."""
    t = at(row["time_s"])
    step = {k: row[k] for k in STEP_FIELDS}
    step["depleted"] = bool(step["depleted"])
    yield "/maggie/step", STEP, t, step
    for col in OBJECTS:
        if col not in schemas:
            schemas[col] = object_schema(col, row[col])
        yield f"/maggie/{col}", schemas[col], t, row[col]
    for level, after_s, reading in row["readings"]:
        when = row["time_s"] + after_s
        yield "/maggie/readings", READING, at(when), {
            "step": row["id"], "level": level, "time_s": when, "after_s": after_s, "reading": reading}


def object_schema(col: str, example: dict[str, Any]) -> dict[str, Any]:
    kind = TEXT if col.startswith("states") else NUMBER
    return {"title": f"maggie_hw.{col}", "type": "object", "properties": {k: kind for k in example}}


def mark_message(entry: dict[str, Any]) -> Message:
    """A journal's plan or load line as its /maggie/plans or /maggie/loads message."""
    if entry.get("kind") == "plan":
        return "/maggie/plans", PLAN, at(entry["robot_s"]), {k: entry.get(k) for k in PLAN["properties"]}
    return "/maggie/loads", LOAD, at(entry["robot_s"]), {k: entry.get(k) for k in LOAD["properties"]}
