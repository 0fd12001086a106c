"""``maggie console``: the operator's client of maggied's control socket.

One-shot commands print a short answer (or the raw JSON reply with ``--json``); ``watch``
is a live rich view: drives and motivations, the dominant one, object states, the current
skill and its progress, Wb against the secure line, the boards' health, and whatever holds
the service (disk full, bus down, boards not ready) with the count of bus reopens.
"""

from __future__ import annotations

import os
import sys
import time
from pathlib import Path
from typing import Any

from rich.console import Console, Group
from rich.panel import Panel
from rich.progress_bar import ProgressBar
from rich.table import Table
from rich.text import Text

from maggie_hw.errors import ConfigError, MaggieError
from maggie_hw.service.doors.control_client import request
from maggie_hw.service.doors.estop import estop_socket_path, send_estop
from maggie_hw.ui.json_out import print_json
from maggie_hw.ui.tables import PIPE_WIDTH


def _ask(path: str, payload: dict[str, Any]) -> dict[str, Any]:
    reply = request(path, payload)
    if not reply.get("ok"):
        raise MaggieError(f"maggied refused {payload['cmd']!r}: {reply.get('error')}")
    return reply


def _load(path: str, payload: dict[str, Any]) -> dict[str, Any]:
    """The file is opened here, with the operator's rights, and passed to the service over the
    socket (SCM_RIGHTS): the service need not see the operator's directories (its unit hides
    ``~`` and ``/tmp``) nor be able to read the file by name."""
    try:
        fd = os.open(payload["path"], os.O_RDONLY | os.O_NONBLOCK | os.O_CLOEXEC)
    except OSError as exc:
        raise MaggieError(f"{payload['path']}: cannot read the tables: {exc.strerror}") from None
    try:
        reply = request(path, payload, timeout=15.0, fd=fd)
    finally:
        os.close(fd)
    if not reply.get("ok"):
        raise MaggieError(f"maggied refused 'load': {reply.get('error')}")
    return reply


def _estop(path: str) -> dict[str, Any]:
    """The e-stop goes by its own socket (a datagram: no client of the control socket can hold
    it up), or by the control socket of a service that has none."""
    quick = estop_socket_path(path)
    if not quick.exists() and Path(path).exists():
        return _ask(path, {"cmd": "estop"})
    reply = send_estop(quick)
    if not reply.get("ok"):
        raise MaggieError(f"maggied refused 'estop': {reply.get('error')}")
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
    skill_row: Table | Text
    if skill:
        progress = skill.get("progress")
        # a grid: the bar is a cell of its own row, so nothing runs on after it
        skill_row = Table.grid(padding=(0, 1))
        skill_row.add_row(Text(f"skill {skill['action']} ({skill['state']})"),
                          ProgressBar(total=1.0, completed=progress or 0.0, width=40),
                          Text(("" if progress is None else f"{100 * progress:3.0f} %")
                               + (f"  {skill['note']}" if skill.get("note") else "")))
    else:
        skill_row = Text("skill: none")
    boards = Text("boards: " + ", ".join(f"{b} {h}" for b, h in (st.get("boards") or {}).items())
                  + (f"   dropped frames {st['dropped_frames']}" if st.get("dropped_frames") else ""))
    flags = Text(estop_said(st) + ("PAUSED" if st.get("paused") else "")
                 + _trouble(st).lstrip("; "), style="bold red")
    parts: list[Any] = [head, Text(f"dominant motivation: {st.get('dominant')}", style="bold"), needs,
             world, skill_row, wb_line, boards, flags]
    if doors := doors_said(st):
        parts.append(Text(doors))
    model = st.get("model")
    if model:
        parts += [Text(plan_said(model)), estimates_table(model.get("estimates") or [])]
    return Group(*parts)


def estop_said(st: dict[str, Any]) -> str:
    """The e-stop, if engaged: since when and by whom (its latch's word)."""
    if not st.get("estop"):
        return ""
    since = st.get("estop_since") or {}
    at = "" if since.get("robot_s") is None else f" since robot time {since['robot_s'] / 3600:.3f} h"
    return (f"E-STOP ENGAGED{at}" + (f" by {since['by']}" if since.get("by") else "")
            + ("" if since.get("durable", True) else " (NOT on disk: a restart would not hold it)") + "  ")


def doors_said(st: dict[str, Any]) -> str:
    """Where the service's doors listen now: the dashboard, Prometheus' metrics, Foxglove (and
    the doors process's restarts, if any)."""
    doors = st.get("doors") or {}
    said = [f"{name} {url}{'metrics' if name == 'metrics' and url.startswith('http') else ''}"
            for name, url in doors.items() if isinstance(url, str) and url]
    restarts = (doors.get("process") or {}).get("restarts")
    line = "serving: " + ", ".join(said) if said else ""
    return line + (f" (the doors process started again {restarts}×)" if restarts and line else "")


def plan_said(model: dict[str, Any]) -> str:
    """When the policy last changed (model-based), and whether a plan is being made."""
    plan = model.get("plan")
    if not plan:
        said = "no plan yet"
    elif plan.get("loaded_from"):             # a plan of `maggie console load`: no version of its own
        said = f"plan loaded from {plan['loaded_from']} at update {plan['at']}"
    else:
        said = (f"plan {plan['version']} in use since update {plan['at']}, "
                f"made from {plan['made_from']} skills")
    if model.get("planning"):
        said += "; planning"
    if model.get("problem"):
        said += f"; {model['problem']}"
    return said


def estimates_table(estimates: list[dict[str, Any]]) -> Table:
    """The world's numbers as model-based estimates them: prior, estimate, 95 % interval, count."""
    table = Table(title="the world's numbers, as measured", box=None)
    for col in ("number", "unit", "prior", "estimate", "95 % interval", "n"):
        # a number's name folds onto a second line rather than lose its end (at 80 columns,
        # or into a pipe, every name was cut to ``objects.player.actions…``)
        table.add_column(col, justify="left" if col in ("number", "unit") else "right",
                         overflow="fold" if col == "number" else "ellipsis")
    for e in estimates:
        ci = e.get("ci95")
        table.add_row(e["key"], e["unit"], _num(e.get("prior")), _num(e.get("value")),
                      "" if not ci else f"{_num(ci[0])} .. {_num(ci[1])}", str(e.get("count", 0)),
                      style="" if e.get("count") else "dim")
    return table


def _num(x: float | None) -> str:
    return "" if x is None else f"{x:.4g}"


def status_line(st: dict[str, Any]) -> str:
    """One plain line of the status (``watch`` when its output is not a terminal)."""
    skill = st.get("skill")
    doing = "no skill" if not skill else (
        f"skill {skill['action']} {skill['state']}"
        + ("" if skill.get("progress") is None else f" {100 * skill['progress']:.0f} %")
        + (f" ({skill['note']})" if skill.get("note") else ""))
    wb, secure = st.get("wellbeing", float("nan")), st.get("secure", 0.0)
    boards = ", ".join(f"{b} {h}" for b, h in (st.get("boards") or {}).items())
    return (f"{st.get('robot_s', 0) / 3600:.3f} h {st.get('state', '?')} {st.get('phase', '?')}: "
            f"dominant {st.get('dominant')}, {doing}, Wb {wb:.2f} "
            f"({'secure' if wb >= secure else 'below secure'}), {st.get('updates', 0)} updates; "
            f"boards {boards}{_trouble(st)}"
            + (f"; {plan_said(st['model'])}" if st.get("model") else ""))


def _trouble(st: dict[str, Any]) -> str:
    """What holds the service, and how often its bus was reopened ("" when all is well)."""
    out = f"; {st['problem']}" if st.get("problem") else ""
    reopens = (st.get("bus") or {}).get("reopens", 0)
    return out + (f"; bus reopened {reopens} times" if reopens else "")


SAID = {"pause": lambda r: "paused: the running skill ends, no other starts until resume",
        "resume": lambda r: "resumed",
        "estop": lambda r: "e-stop engaged: the base is halted, no skill starts until release",
        "release": lambda r: "e-stop released",
        "phase": lambda r: f"phase {r['phase']}",
        "save": lambda r: f"saved {r['updates']} updates to {r['saved']}",
        "load": lambda r: f"tables from {r['file']} loaded at update {r['at']} (journaled, kept as "
                          f"{r['kept_as']})"}


def dashboard_url(dashboard: dict[str, Any], role: str) -> str:
    """The page's address with the role's token after ``#`` — a fragment, which the browser
    never sends to a server (no proxy's log can hold it); on a Unix socket, the path a proxy
    fronts."""
    url, token = dashboard["url"], dashboard[role]
    if url.startswith("unix:"):
        return f"{url} — through the proxy that fronts it: /#token={token}"
    return f"{url}#token={token}"


def console_for(stream: Any = None) -> Console:
    """The console's output: a terminal's width on a terminal; into a pipe or a file, no width
    at all to fold a name into (``objects.player.actions.go_to_player.duratio`` / ``n_s``
    came out of ``console status | grep``)."""
    stream = sys.stdout if stream is None else stream
    tty = hasattr(stream, "isatty") and stream.isatty()
    return Console(file=stream) if tty else Console(file=stream, width=PIPE_WIDTH)


def run_console(path: str, action: str, value: str | None, as_json: bool = False,
                count: int = 0, interval: float = 0.5) -> int:
    out = console_for()
    if action == "watch":
        return _watch(path, out, as_json, count, interval)
    payload: dict[str, Any] = {"cmd": action}
    if action == "phase":
        if value not in ("explore", "exploit"):
            raise ConfigError("maggie console phase: give explore or exploit")
        payload["phase"] = value
    elif action == "dashboard-url":
        if value not in (None, "operator", "viewer"):
            raise ConfigError("maggie console dashboard-url: give operator (the default) or viewer")
        payload["cmd"] = "dashboard"
    elif action == "load":
        if not value:
            raise ConfigError("maggie console load: give the tables file (from maggie train)")
        payload["path"] = str(Path(value).resolve())          # the service has its own directory
    elif value is not None:
        raise ConfigError(f"maggie console {action} takes no value")
    if action == "estop":
        reply = _estop(path)
    elif action == "load":
        reply = _load(path, payload)
    else:
        reply = _ask(path, payload)
    if as_json:
        print_json(reply)
    elif action == "dashboard-url":
        print(dashboard_url(reply["dashboard"], value or "operator"))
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
        print(SAID[action](reply))
    return 0


def _watch(path: str, out: Console, as_json: bool, count: int, interval: float) -> int:
    """A live view on a terminal; otherwise (a pipe, a log) one line per update."""
    frames = 0
    live_view = out.is_terminal and not as_json
    live = None
    if live_view:
        from rich.live import Live

        live = Live(console=out, auto_refresh=False, transient=False)
        live.start()
    last: tuple[Any, ...] | None = None
    try:
        while True:
            st = _ask(path, {"cmd": "status"})["status"]
            # into a pipe or a log: a line per update (or change of state), not per look
            seen = (st.get("updates"), st.get("state"), st.get("problem"))
            if live is None and seen == last:
                time.sleep(interval)
                continue
            last = seen
            if live is not None:
                live.update(Panel(status_view(st), title="Maggie"), refresh=True)
            elif as_json:
                print_json(st)
            else:
                print(status_line(st), flush=True)
            frames += 1
            if count and frames >= count:
                break
            time.sleep(interval)
    except KeyboardInterrupt:
        pass
    finally:
        if live is not None:
            live.stop()
    return 0
