"""Table 3 from a decision log: the exact per-step integrals summed per phase."""

from __future__ import annotations

from typing import Any

from maggie_hw.decision.schedule import PHASES
from maggie_hw.service.readers.log_set import LogSet


def phases_from_log(log: LogSet) -> dict[str, dict[str, Any]]:
    acc = {p: {"duration": 0.0, "wb": 0.0, "secure": 0.0, "depletions": 0, "decisions": 0}
           for p in PHASES}
    for row in log.rows():
        a = acc.setdefault(row["phase"], {"duration": 0.0, "wb": 0.0, "secure": 0.0,
                                          "depletions": 0, "decisions": 0})
        a["duration"] += row["duration_s"]
        a["wb"] += row["wb_integral"]
        a["secure"] += row["secure_s"]
        a["depletions"] += row["depleted"]
        a["decisions"] += 1
    out = {}
    for phase, a in acc.items():
        if not a["decisions"]:
            continue
        d = a["duration"]
        out[phase] = {"wellbeing_mean": a["wb"] / d if d else float("nan"), "wellbeing_ci95": None,
                      "secure_fraction": a["secure"] / d if d else float("nan"),
                      "secure_fraction_interval": None, "depletions": float(a["depletions"]),
                      "decisions": float(a["decisions"]), "hours": d / 3600.0}
    return out


def report_from_log(log: LogSet) -> dict[str, Any]:
    """The JSON shape of ``maggie simulate --json``, one run: the log's."""
    return {"scenario": log.scenario, "seeds": 1,
            "results": [{"policy": log.policy or "unrecorded", "phases": phases_from_log(log)}]}
