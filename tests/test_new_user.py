"""What a new user hits first: the bus a run really uses, frame logs in every format, the line
an error names, scenarios that would hang, tables too large to build, progress, plots, the
warning for a distorting time scale, and the packaging basics."""

import json
import os
import subprocess
import sys
from pathlib import Path

import can
import matplotlib
import numpy as np
import pytest

import maggie_hw
from maggie_hw.assembly.buses import python_can_configuration
from maggie_hw.cli import main
from maggie_hw.cli.run import faithful_scale
from maggie_hw.errors import ConfigError, ScenarioError
from maggie_hw.runs.many import simulate
from maggie_hw.scenario import load_scenario, parse_scenario
from maggie_hw.service.config import load_config
from maggie_hw.service.readers.plots import GAP_LABEL, _series, drives_figure, qvalue_figure, wellbeing_figure
from maggie_hw.service.state.decision_log import DecisionLog
from maggie_hw.ui.progress import RunProgress

from conftest import lab_text

ROOT = Path(__file__).parent.parent


# -- which bus ------------------------------------------------------------------------------
@pytest.fixture
def no_can_config(monkeypatch, tmp_path):
    for k in ("CAN_INTERFACE", "CAN_CHANNEL", "CAN_BITRATE", "CAN_CONFIG", "CAN_INTERFACE_MAGGIE",
              "CAN_CHANNEL_MAGGIE"):
        monkeypatch.delenv(k, raising=False)
    monkeypatch.setattr(can.util, "CONFIG_FILES", [str(tmp_path / "none.conf")])
    return monkeypatch


def test_python_cans_environment_chooses_the_bus(no_can_config, capsys):
    assert python_can_configuration() == ({}, "")
    no_can_config.setenv("CAN_INTERFACE", "socketcan")
    no_can_config.setenv("CAN_CHANNEL", "can0")
    config, source = python_can_configuration()
    assert config["interface"] == "socketcan" and source == "CAN_INTERFACE, CAN_CHANNEL"
    # maggie run then drives that bus, and says so first; with no SocketCAN here it fails clearly
    assert main(["run", "--hours", "0.01", "--quiet"]) == 2
    err = capsys.readouterr().err.splitlines()
    assert err[0] == ("maggie run: the robot's bus, interface=socketcan channel=can0 "
                      "(from CAN_INTERFACE, CAN_CHANNEL), time scale 1")
    assert "cannot open the CAN bus" in err[-1]


def test_can_conf_chooses_the_bus(no_can_config, tmp_path):
    conf = tmp_path / "can.conf"
    conf.write_text("[maggie]\ninterface = slcan\nchannel = /dev/maggie-can\nbitrate = 1000000\n")
    no_can_config.setattr(can.util, "CONFIG_FILES", [str(conf)])
    config, source = python_can_configuration()
    assert (config["interface"], config["channel"]) == ("slcan", "/dev/maggie-can")
    assert source == f"[maggie] of {conf}"


def test_without_configuration_the_virtual_lab_says_so(no_can_config, capsys):
    assert main(["run", "--hours", "0.01", "--quiet", "--json"]) == 0
    assert capsys.readouterr().err.startswith("maggie run: the emulated lab on an in-process virtual bus")


def test_the_virtual_lab_says_what_configuration_it_leaves_unused_and_config_needs_one(no_can_config, capsys):
    """``CAN_INTERFACE=socketcan maggie run --bus virtual`` said "no CAN interface is
    configured"; ``--bus config`` with nothing configured said "python-can's configuration
    (from python-can's configuration)" and pointed at a file ``maggie run`` does not read."""
    no_can_config.setenv("CAN_INTERFACE", "socketcan")
    assert main(["run", "--bus", "virtual", "--hours", "0.01", "--quiet", "--json"]) == 0
    first = capsys.readouterr().err.splitlines()[0]
    assert "--bus virtual: interface=socketcan from CAN_INTERFACE is not used" in first
    assert "no CAN interface is configured" not in first
    no_can_config.delenv("CAN_INTERFACE")
    assert main(["run", "--bus", "config", "--hours", "0.01"]) == 2
    err = capsys.readouterr().err
    assert "names no interface" in err and "[maggied.bus]" not in err and len(err.splitlines()) == 1


def test_a_plain_run_is_at_a_faithful_scale_and_lockstep_says_what_its_scale_does(no_can_config, capsys):
    """Plain ``maggie run`` ran at 1000, then warned that 1000 distorts (300 or less is
    faithful); ``--lockstep --time-scale 100`` took the scale without a word."""
    from maggie_hw.cli.run import VIRTUAL_SCALE

    assert main(["run", "--hours", "0.01", "--quiet", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["time_scale"] == VIRTUAL_SCALE <= 300
    assert main(["run", "--lockstep", "--time-scale", "100", "--hours", "0.01", "--quiet", "--json"]) == 0
    first = capsys.readouterr().err.splitlines()[0]
    assert "in lockstep" in first and "--time-scale 100: the boards' bus time runs 100 times slower" in first


@pytest.mark.parametrize("ext", ["asc", "blf", "csv", "db", "log", "trc", "txt"])
def test_every_frame_log_format_python_can_writes(tmp_path, capsys, ext, no_can_config):
    path = tmp_path / f"frames.{ext}"
    assert main(["run", "--hours", "0.02", "--quiet", "--json", "--can-log", str(path)]) == 0
    assert capsys.readouterr().out.startswith('{"scenario": "lab"')          # results are not lost
    if ext == "txt":
        assert "ID:      701" in path.read_text() and "ID:      182" in path.read_text()
    else:
        ids = {m.arbitration_id for m in can.LogReader(str(path))}
        assert {0x701, 0x182, 0x202} <= ids


def test_a_log_format_that_needs_a_missing_package_is_one_line(tmp_path, capsys, no_can_config):
    assert main(["run", "--hours", "0.01", "--quiet", "--can-log", str(tmp_path / "x.unknown")]) == 2
    assert capsys.readouterr().err.splitlines()[-1].startswith("maggie: error: --can-log")


def test_the_virtual_lab_channel_is_never_read_as_a_channel_number():
    """Frame loggers read a trailing number of a channel name as its number: BLF's is 16 bits,
    and a lab channel ending in hex digits (one run in ten) broke the log and the robot."""
    from can.util import channel2int

    from maggie_hw.assembly.virtual import open_virtual_lab
    from maggie_hw.clock import ScaledClock
    from maggie_hw.scenario import load_scenario

    for seed in range(20):
        with open_virtual_lab(load_scenario("lab"), ScaledClock(1000.0), seed) as lab:
            assert channel2int(lab.robot_bus.channel_id) is None


def test_a_frame_log_that_fails_ends_the_log_not_the_robot(tmp_path, capsys, no_can_config, monkeypatch):
    class Breaks(can.Listener):
        def __init__(self, path):
            self.seen = 0

        def on_message_received(self, msg):
            self.seen += 1
            if self.seen == 50:
                raise OSError(28, "No space left on device")

        def stop(self):
            pass

    monkeypatch.setattr(can, "Logger", Breaks)
    log = tmp_path / "steps.sqlite"
    assert main(["run", "--hours", "0.05", "--quiet", "--json", "--can-log", str(tmp_path / "f.log"),
                 "--decision-log", str(log)]) == 0
    captured = capsys.readouterr()
    assert "--can-log" in captured.err and "stopped after 49 frames: OSError" in captured.err
    assert json.loads(captured.out)["results"][0]["phases"]["explore"]["decisions"] > 3
    db = DecisionLog(log, create=False)
    statuses = [r["status"] for r in db.rows()]
    db.close()
    assert statuses.count("succeeded") >= len(statuses) - 1        # the boards were never lost


# -- the line an error names ------------------------------------------------------------------
def line_of(text, needle):
    return text.splitlines().index(needle) + 1


def test_errors_in_arrays_of_tables_name_their_own_line():
    text = lab_text()
    bad = text.replace("mean_s = 1200", "mean_s = -5")
    with pytest.raises(ScenarioError) as e:
        parse_scenario(bad, "lab.toml")
    assert e.value.line == line_of(bad, "mean_s = -5")
    second = text.rfind("value = 2.0")
    bad = text[:second] + 'value = "two"' + text[second + len("value = 2.0"):]
    with pytest.raises(ScenarioError) as e:
        parse_scenario(bad, "lab.toml")
    assert e.value.key == "stimuli[1].value" and e.value.line == line_of(bad, 'value = "two"')


def test_a_toml_syntax_error_names_the_line_of_the_unclosed_bracket():
    text = lab_text()
    bad = text.replace('states = ["far", "near_off", "near_on"]', 'states = ["far", "near_off", "near_on"')
    with pytest.raises(ScenarioError) as e:
        parse_scenario(bad, "lab.toml")
    assert e.value.line == line_of(bad, 'states = ["far", "near_off", "near_on"')


def test_a_personality_typo_in_the_service_config_names_the_config_line(tmp_path):
    cfg = tmp_path / "maggied.toml"
    cfg.write_text('[maggied]\nhardware = "sim"\n\n[personality]\ngama = 0.9\n')
    config = load_config(cfg)
    from maggie_hw.scenario import load_scenario
    with pytest.raises(Exception) as e:
        load_scenario(config.scenario, config.personality, (config.source, config.text))
    assert str(e.value).startswith(f"{cfg}:5: personality.gama: unknown key")


# -- never a hang -------------------------------------------------------------------------------
STILL = """[scenario]
name = "still"
[wellbeing]
ideal = 10.0
secure = 5.0
[motivations]
activation = 1.0
order = ["m"]
[drives.d]
motivation = "m"
weight = 0.1
growth_per_minute = 1.0
saturation = 10.0
[objects.thing]
states = ["a", "b"]
[objects.thing.actions.flip]
from = ["a"]
duration_s = FLIP
to = "b"
[objects.thing.actions.rest]
from = ["b"]
duration_s = 0
"""


def test_a_world_where_time_cannot_pass_is_refused_or_stopped(tmp_path, capsys):
    frozen = tmp_path / "frozen.toml"
    frozen.write_text(STILL.replace("FLIP", "0"))
    assert main(["simulate", "--scenario", str(frozen), "--quiet"]) == 2
    assert "every action takes 0 s" in capsys.readouterr().err
    stuck = tmp_path / "stuck.toml"                 # one step forward, then only a 0 s action
    stuck.write_text(STILL.replace("FLIP", "10"))
    assert main(["simulate", "--scenario", str(stuck), "--quiet", "--seeds", "1"]) == 2
    assert "robot time stands still" in capsys.readouterr().err
    storm = tmp_path / "storm.toml"
    storm.write_text(STILL.replace("FLIP", "10") + '[[events]]\nname = "e"\nwhile = { thing = "b" }\n'
                     'mean_s = 0.001\nset = { thing = "a" }\n')
    assert main(["simulate", "--scenario", str(storm), "--quiet"]) == 2
    assert "events[0].mean_s: expected a number >= 1" in capsys.readouterr().err


def test_flat_runs_on_a_joint_state_too_large_for_a_table_and_refuses_to_build_it_whole(tmp_path, capsys):
    text = lab_text() + "".join(
        f'\n[objects.lamp{k}]\nstates = ["off", "on"]\n[objects.lamp{k}.actions.switch_on_{k}]\n'
        f'from = ["off"]\nduration_s = 10\nto = "on"\n' for k in range(40))
    path = tmp_path / "lamps.toml"
    path.write_text(text)
    assert main(["simulate", "--scenario", str(path), "--policy", "flat", "--seeds", "2",
                 "--hours", "0.5", "--quiet"]) == 0
    assert "| flat   | exploit |" in capsys.readouterr().out      # 1.3e12 joint states, stored sparsely
    scenario = load_scenario(path)
    result = simulate(scenario, "flat", 0, hours={"explore": 0.5, "exploit": 0.1})
    table = result.agent.policy.tables
    assert 0 < len(table.rows) <= result.phases["explore"].decisions + result.phases["exploit"].decisions
    with pytest.raises(ConfigError, match=r"the flat table of this scenario has .* entries: too many"):
        table.dense()


# -- progress and plots ---------------------------------------------------------------------------
def test_progress_never_runs_past_its_total(capsys):
    with RunProgress(100.0, label="robot-s") as p:
        p.advance("a", 60)
        p.advance("b", 60)                           # a phase's last step overruns its end
        p.advance("c", 30)
    lines = capsys.readouterr().err.splitlines()
    assert lines[-1] == "[100/100 robot-s] b" and p.done == 100.0


def test_the_bar_counts_work_not_runs(lab):
    """A model-based robot-hour costs several of the paper's (it plans): the bar weighs a run
    by its hours and its policy, so it is not 'almost done' with the planner's runs ahead."""
    from maggie_hw.runs.many import RELATIVE_COST, all_tasks, curve_tasks, task_work

    tasks = all_tasks(lab, ["oql", "model-based"], [0, 1])
    work = [task_work(t) for t in tasks]
    assert work[0] == work[1] == 12.0                   # 6 h + 6 h of the paper's protocol
    assert work[2] == work[3] == 12.0 * RELATIVE_COST["model-based"] > 3 * work[0]
    longer = curve_tasks(lab, ["oql"], [0], [1.0, 96.0], exploit_hours=6.0)
    assert [task_work(t) for t in longer] == [7.0, 102.0]


def rows_with_a_gap():
    def row(t, d, wb, phase="explore", status="succeeded", reason=""):
        return {"time_s": t, "duration_s": d, "wellbeing": wb, "wellbeing_after": wb - 1, "phase": phase,
                "status": status, "reason": reason, "drives": {"boredom": 1.0, "calm": 2.0, "energy": 0.0},
                "drives_after": {"boredom": 2.0, "calm": 3.0, "energy": 0.0}}
    return [row(0, 60, 18), row(60, 30, 17, status="canceled", reason="e-stop"),
            row(600, 60, 16, phase="exploit")]                  # paused for 510 s


def test_lines_break_across_pauses():
    t, v = _series(rows_with_a_gap(), lambda r: r["wellbeing"], lambda r: r["wellbeing_after"])
    assert np.isnan(v).sum() == 1 and v[4] != v[4] and t[4] == 1.5      # the break, at 90 s


def test_plots_have_titles_labels_one_scale_and_marks(lab):
    from maggie_hw.decision.layout import ActionLayout
    from maggie_hw.decision.qtables import ObjectQTables

    tables = ObjectQTables(ActionLayout(lab), 1.0)
    tables.tables[0][2, 0, 0] = 7.5
    fig = qvalue_figure(tables, lab, "fun")
    axes = [ax for ax in fig.axes if ax.axison]
    assert axes[0].get_ylabel() == "Q-value"
    assert len({ax.get_ylim() for ax in axes}) == 1                      # one scale for all panels
    rows = rows_with_a_gap()
    for fig in (wellbeing_figure(rows, lab, "oql"), drives_figure(rows, lab)):
        ax = fig.axes[0]
        assert ax.get_title() and ax.get_ylabel()
        labels = ax.get_legend_handles_labels()[1]
        assert {GAP_LABEL, "e-stop", "exploit starts"} <= set(labels)
        assert "paused or e-stopped" not in GAP_LABEL      # the log does not say which
        assert ax.get_legend().get_bbox_to_anchor().x0 > ax.get_position().x1 * fig.bbox.width - 1
    matplotlib.pyplot.close("all")


# -- time scale ---------------------------------------------------------------------------------
def test_the_faithful_time_scale_by_hand():
    # 5 % late at scale 2000: 1 % would be at 400
    assert faithful_scale(2000, 0.05) == 400
    assert faithful_scale(1000, 0.066) == 100 and faithful_scale(250, 0.0) == 250


def test_a_distorting_time_scale_is_warned_about(capsys, no_can_config):
    # at 100,000 robot-s per wall second even 0.1 ms of wall time per skill is 10 robot-s
    assert main(["run", "--hours", "0.2", "--quiet", "--json", "--time-scale", "100000"]) == 0
    captured = capsys.readouterr()
    out = json.loads(captured.out)
    assert out["lag"]["distorting"] and out["lag"]["skills"] > 0
    assert "results are distorted" in captured.err


# -- packaging ------------------------------------------------------------------------------------
def test_packaging_basics(capsys):
    assert "MIT License" in (ROOT / "LICENSE").read_text()
    assert (Path(maggie_hw.__file__).parent / "py.typed").exists()
    assert maggie_hw.__version__ in (ROOT / "CHANGELOG.md").read_text()
    with pytest.raises(SystemExit) as e:
        main(["--version"])
    assert e.value.code == 0 and capsys.readouterr().out.strip() == f"maggie-hw {maggie_hw.__version__}"
    done = subprocess.run([sys.executable, "-m", "maggie_hw.cli", "--print-completion", "bash"],
                          capture_output=True, text=True, timeout=60)
    assert done.returncode == 0 and "simulate" in done.stdout and "--scenario" in done.stdout



def into_a_closed_pipe(*argv, env=None):
    """``maggie ARGV | head -0``: its output goes to a pipe whose reader has already gone."""
    import subprocess
    import sys
    read, write = os.pipe()
    os.close(read)                                  # the reader is gone before the first write
    try:
        done = subprocess.run([sys.executable, "-m", "maggie_hw.cli", *argv], stdout=write,
                              stderr=subprocess.PIPE, text=True, timeout=120,
                              env={**os.environ, **(env or {})})
    finally:
        os.close(write)
    return done


@pytest.mark.parametrize("argv", [["--print-completion", "bash"], ["scenario", "lab"],
                                  ["simulate", "--hours", "0.2", "--seeds", "1", "--json"]])
def test_output_into_a_closed_pipe_ends_quietly(argv):
    """``maggie scenario F | head -2`` and the like gave a BrokenPipeError traceback."""
    done = into_a_closed_pipe(*argv)
    assert "Error" not in done.stderr and "Traceback" not in done.stderr, done.stderr
    assert done.returncode == 141


def test_console_watch_into_a_closed_pipe_ends_quietly(tmp_path):
    from service_helpers import Daemon, write_config
    d = Daemon(write_config(tmp_path, time_scale="500"))
    try:
        d.wait_for("maggied: ready")
        done = into_a_closed_pipe("console", "watch", "--socket", str(tmp_path / "ctl.sock"))
    finally:
        assert d.terminate() == 0
    assert done.stderr == "" and done.returncode == 141, done.stderr


def strict_json(text):
    """``text`` parsed as JSON is: NaN and Infinity are not JSON."""
    def refuse(word):
        raise ValueError(f"{word} is not JSON")
    return json.loads(text, parse_constant=refuse)


def test_json_is_always_json_and_a_phase_without_decisions_has_no_figures(capsys, no_can_config):
    """``--json`` printed ``"wellbeing_mean": NaN``; ``maggie run --hours 0`` printed a mean Wb
    of 19.998 and 100.0 % secure over 0 decisions."""
    from maggie_hw.cli import main
    assert main(["simulate", "--explore-hours", "0.2", "--exploit-hours", "0", "--seeds", "1",
                 "--json"]) == 0
    exploit = strict_json(capsys.readouterr().out)["results"][0]["phases"]["exploit"]
    assert exploit["decisions"] == 0 and exploit["wellbeing_mean"] is None
    assert exploit["secure_fraction"] is None
    assert main(["run", "--hours", "0", "--time-scale", "100"]) == 0
    rows = [line for line in capsys.readouterr().out.splitlines() if line.startswith("| oql")]
    assert len(rows) == 2 and all(r.split("|")[6].strip() == "0.0" for r in rows)    # decisions
    assert all(r.split("|")[3].strip() == "—" and r.split("|")[4].strip() == "—" for r in rows)
    assert main(["run", "--hours", "0", "--time-scale", "100", "--json"]) == 0
    for phase in strict_json(capsys.readouterr().out)["results"][0]["phases"].values():
        assert phase["wellbeing_mean"] is None and phase["secure_fraction"] is None


def test_the_session_make_run_shows_is_faithful(capsys, no_can_config):
    """``make run`` ended with ``maggie run --hours 1 --time-scale 1000``, which warned that its
    own results were distorted. The command it runs now gives no warning and no lag."""
    from maggie_hw.cli import main
    makefile = (Path(__file__).parent.parent / "Makefile").read_text()
    recipe = makefile.split("\nrun:", 1)[1].split("\n\n", 1)[0]
    line = next(x for x in recipe.splitlines() if "maggie run" in x)
    argv = line.split("maggie run", 1)[1].split()
    assert main(["run", *argv]) == 0
    said = capsys.readouterr()
    assert "warning" not in said.err and "skills end 0.00 robot-s late" in said.out


def test_options_that_conflict_are_refused_not_ignored(capsys, no_can_config, tmp_path):
    """``--compare --policy oql`` ran all five; ``hardware-sim --slcan -i socketcan`` ignored
    ``-i``; ``maggied --hardware can`` with no bus said ``Unknown interface type "None"``."""
    from maggie_hw.cli import main
    from maggie_hw.service.maggied import main as maggied
    assert main(["simulate", "--compare", "--policy", "oql", "--hours", "0.1"]) == 2
    assert "give --compare or --policy, not both" in capsys.readouterr().err
    assert main(["hardware-sim", "--slcan", "-i", "socketcan"]) == 2
    assert "give one or the other" in capsys.readouterr().err
    config = tmp_path / "m.toml"
    config.write_text(f'[maggied]\nhardware = "can"\nstate_dir = "{tmp_path / "s"}"\n'
                      f'socket = "{tmp_path / "c.sock"}"\n')
    assert maggied(["--config", str(config)]) == 2
    err = capsys.readouterr().err
    assert "no CAN bus is configured" in err and "None" not in err


def command_usages() -> str:
    """The usage line of ``maggie``, each of its commands, and ``maggied``, at 100 columns."""
    import argparse

    from maggie_hw.cli import build_parser
    from maggie_hw.service.maggied import build_parser as daemon_parser
    out: list[str] = []

    def walk(parser):
        out.append(parser.format_usage().strip())
        for action in parser._actions:
            if isinstance(action, argparse._SubParsersAction):
                for sub in dict.fromkeys(action.choices.values()):
                    walk(sub)

    walk(build_parser())
    walk(daemon_parser())
    return "\n".join(out)


def test_the_commands_with_steps_have_real_subcommands_and_a_default_step(capsys):
    """``maggie sweep`` and ``maggie scenario`` are parsers with steps of their own (run |
    report, show | generate); the bare forms the README shows still mean the first."""
    import argparse

    from maggie_hw.cli import build_parser, with_default_step

    def helps(parser):                                # every --help renders (a bare % did not)
        yield parser.format_help()
        for action in parser._actions:
            if isinstance(action, argparse._SubParsersAction):
                for sub in dict.fromkeys(action.choices.values()):
                    yield from helps(sub)
    assert all(helps(build_parser()))
    assert with_default_step(["sweep", "s.toml"]) == ["sweep", "run", "s.toml"]
    assert with_default_step(["sweep", "report", "r.csv"]) == ["sweep", "report", "r.csv"]
    assert with_default_step(["scenario"]) == ["scenario", "show"]
    generate = ["scenario", "generate", "--count", "1"]
    assert with_default_step(generate) == generate
    assert with_default_step(["scenario", "-h"]) == ["scenario", "-h"]
    assert with_default_step(["--print-completion", "bash"]) == ["--print-completion", "bash"]
    with pytest.raises(SystemExit) as refused:                          # a run's option, refused
        main(["sweep", "report", "r.csv", "--jobs", "2"])
    assert refused.value.code == 2 and "unrecognized arguments: --jobs 2" in capsys.readouterr().err


def test_no_module_is_over_400_lines():
    """A module a newcomer can read through: none of the package's over 400 lines, but the
    compiled planning world's (``planning/fast_world.py``: one numba kernel, kept whole)."""
    package = ROOT / "maggie_hw"
    long = {str(m.relative_to(package)): n for m in package.rglob("*.py")
            if (n := len(m.read_text().splitlines())) > 400}
    assert set(long) == {"planning/fast_world.py"}, long


def test_every_module_names_its_tests():
    """A unit test is found from its module: docs/testing.md lists every module of the
    package with the test files that hold it, and every file it names is there."""
    import re
    page = (ROOT / "docs" / "testing.md").read_text()
    rows = page.split("<!-- modules:begin -->\n", 1)[1].split("<!-- modules:end -->", 1)[0]
    listed = dict(re.findall(r"^\| `([^`]+)` \| (.+) \|$", rows, flags=re.M))
    package = ROOT / "maggie_hw"
    modules = {str(m.relative_to(package)) for m in package.rglob("*.py")
               if m.name not in ("__init__.py", "__main__.py") and "__pycache__" not in m.parts}
    assert set(listed) == modules
    named = {t for tests in listed.values() for t in re.findall(r"`([^`]+)`", tests)}
    assert named and all((ROOT / "tests" / t).is_file() for t in named)


def test_the_readme_lists_every_option_of_every_command(monkeypatch):
    """Options were in ``--help`` and nowhere in the README (``run --bus config``, ``console
    --interval``, ``calibrate --name``, ``--scenario`` on hardware-sim, plot and diagrams)."""
    monkeypatch.setenv("COLUMNS", "100")
    readme = (Path(__file__).parent.parent / "docs" / "commands.md").read_text()
    shown = readme.split("<!-- usage:begin -->\n```\n", 1)[1].split("\n```\n<!-- usage:end -->", 1)[0]
    assert shown == command_usages()


def test_the_plots_shade_holds_not_lag_and_no_interval_past_what_a_figure_can_be():
    """"paused or e-stopped" bands marked the 1.1–1.6 s gaps of a time-scaled stack's lag; the
    CI shading of the learning curves and sweep plots went past 100 %."""
    from maggie_hw.service.readers.plots import gap_threshold
    from maggie_hw.ui.curves import ci_band
    from maggie_hw.ui.sweep_report import metric_bounds
    rows, t = [], 0.0
    for k in range(40):
        rows.append({"time_s": t, "duration_s": 30.0})
        t += 30.0 + (300.0 if k == 20 else 1.1 + 0.5 * (k % 2))    # lag after each; a pause once
    threshold = gap_threshold(rows)
    gaps = [b["time_s"] - a["time_s"] - a["duration_s"] for a, b in zip(rows, rows[1:])]
    assert [g > threshold for g in gaps].count(True) == 1 and max(gaps) > threshold
    assert ci_band([99.0, 50.0], [5.0, 5.0], 0.0, 100.0) == ([94.0, 45.0], [100.0, 55.0])
    assert ci_band([1.0], [3.0], 0.0, 100.0) == ([0.0], [4.0])
    assert metric_bounds("exploit.secure_fraction") == (0.0, 100.0)
    assert metric_bounds("exploit.depletions") == (0.0, None)
    assert metric_bounds("exploit.wellbeing_mean") == (None, None)


def test_a_learning_curve_names_its_hours_in_plain_numbers(tmp_path, monkeypatch):
    """Log-axis ticks read ``6×10⁻¹``: the hours explored are the ticks, as numbers."""
    import matplotlib.pyplot as plt

    from maggie_hw.ui.curves import plot_curves
    seen = {}
    monkeypatch.setattr(plt, "close", lambda fig: seen.setdefault("fig", fig))
    curves = {"scenario": "lab", "prior": "lab", "seeds": 3, "exploit_hours": 6.0, "curves": [
        {"policy": "oql", "points": [{"explore_hours": h, "secure_fraction": 0.9,
                                      "secure_fraction_interval": [0.7, 1.0]}
                                     for h in (0.25, 0.6, 1.0, 3.0)]}]}
    plot_curves(curves, tmp_path / "c.png")
    ax = seen["fig"].axes[0]
    labels = [t.get_text() for t in ax.get_xticklabels()]
    assert labels == ["0.25", "0.6", "1", "3"]
    assert all(not t.get_text() for t in ax.xaxis.get_minorticklabels())
    band = ax.collections[0].get_paths()[0].vertices[:, 1]
    assert band.max() <= 100.0 + 1e-9


def test_the_simulators_tables_in_the_docs_are_what_their_commands_print_now():
    """docs/results.md was out of date: Table 3's model-based rows printed 18.379 / 18.424
    against 18.370 / 18.418 in the docs, a change of the estimator never re-run. The fast
    tables are written by ``make results`` between markers, and each is, but for the wall time
    on its title line, exactly what its command prints today."""
    done = subprocess.run([sys.executable, str(ROOT / "bench" / "results.py"), "--check"],
                          capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-2000:]
