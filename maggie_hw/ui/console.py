"""``maggie console``: the operator's client of maggied's control socket.

One-shot commands print a short answer (or the raw JSON reply with ``--json``); ``watch``
is a live rich view: drives and motivations, the dominant one, object states, the current
skill and its progress, Wb against the secure line, and the boards' health.
"""

from __future__ import annotations

import json
import sys
import time
from typing import Any

from rich.console import Console, Group
from rich.panel import Panel
from rich.progress_bar import ProgressBar
from rich.table import Table
from rich.text import Text

from maggie_hw.errors import ConfigError, MaggieError
from maggie_hw.service.control import request


def _ask(path: str, payload: dict[str, Any]) -> dict[str, Any]:
    reply = request(path, payload)
    if not reply.get("ok"):
        raise MaggieError(f"maggied refused {payload['cmd']!r}: {reply.get('error')}")
    return reply


def status_view(st: dict[str, Any]) -> Group:
    head = Text.assemble(("maggied ", "bold"), (st.get("state", "?"), "bold green"),
                         f"  phase {st.get('phase')}  updates {st.get('updates')}  "
                         f"robot time {st.get('robot_s', 0) / 3600:.2f} h")
    needs = Table(title="needs", box=None)
    for col in ("drive", "value", "motivation", "value "):
        needs.add_column(col, justify="right" if "value" in col else "left")
    mots = st.get("motivations") or {}
    links = st.get("drive_motivation") or {}
    for d, v in (st.get("drives") or {}).items():
        m = links.get(d, "")
        mv = mots.get(m, 0.0)
        style = "bold magenta" if m == st.get("dominant") else ""
        needs.add_row(d, f"{v:.1f}", Text(m, style=style), f"{mv:.1f}")
    world = Table(title="world", box=None)
    world.add_column("object")
    world.add_column("state")
    for o, s in (st.get("states") or {}).items():
        world.add_row(o, s)
    wb, secure = st.get("wellbeing", 0.0), st.get("secure", 0.0)
    wb_line = Text.assemble(f"Wb {wb:6.2f}  ", ("secure" if wb >= secure else "below secure",
                                                  "green" if wb >= secure else "red"),
                            f" (secure line {secure:g})")
    skill = st.get("skill")
    skill_row: Group | Text
    if skill:
        progress = skill.get("progress")
        skill_row = Group(Text(f"skill {skill['action']} ({skill['state']})"),
                          ProgressBar(total=1.0, completed=progress or 0.0, width=40))
    else:
        skill_row = Text("skill: none")
    boards = Text("boards: " + ", ".join(f"{b} {h}" for b, h in (st.get("boards") or {}).items())
                  + (f"   dropped frames {st['dropped_frames']}" if st.get("dropped_frames") else ""))
    flags = Text(("E-STOP ENGAGED  " if st.get("estop") else "") + ("PAUSED" if st.get("paused") else ""),
                 style="bold red")
    return Group(head, Text(f"dominant motivation: {st.get('dominant')}", style="bold"), needs,
                 world, skill_row, wb_line, boards, flags)


def run_console(path: str, action: str, value: str | None, as_json: bool = False,
                count: int = 0, interval: float = 0.5) -> int:
    out = Console()
    if action == "watch":
        from rich.live import Live

        frames = 0
        with Live(console=out, auto_refresh=False, transient=False) as live:
            while True:
                st = _ask(path, {"cmd": "status"})["status"]
                live.update(Panel(status_view(st), title="Maggie"), refresh=True)
                frames += 1
                if count and frames >= count:
                    break
                try:
                    time.sleep(interval)
                except KeyboardInterrupt:
                    break
        return 0
    payload: dict[str, Any] = {"cmd": action}
    if action == "phase":
        if value not in ("explore", "exploit"):
            raise ConfigError("maggie console phase: give explore or exploit")
        payload["phase"] = value
    elif value is not None:
        raise ConfigError(f"maggie console {action} takes no value")
    reply = _ask(path, payload)
    if as_json:
        json.dump(reply, sys.stdout)
        sys.stdout.write("\n")
    elif action == "status":
        out.print(status_view(reply["status"]))
    elif action == "qtable":
        table = Table("object", "inner", "state", "action", "Q")
        for obj, per_inner in reply["qtable"].items():
            for inner, per_state in per_inner.items():
                for state, acts in per_state.items():
                    for a, q in acts.items():
                        table.add_row(obj, inner, state, a, f"{q:.3f}")
        out.print(table)
    else:
        out.print({k: v for k, v in reply.items() if k != "ok"})
    return 0
