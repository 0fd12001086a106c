"""What a new user and an operations team hit, fourth round: each test is one thing that went
wrong, tried as they tried it — the command line, the files it writes, the lines it says."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from maggie_hw.cli import main

from service_helpers import run_to_end, write_config

GLASS = Path(__file__).parent / "scenarios" / "glass.toml"


def maggied(*args: str, cwd: Path, env: dict | None = None) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "maggie_hw.service.maggied", *args], cwd=cwd,
                          capture_output=True, text=True, timeout=120, env=env)


def test_a_world_the_boards_cannot_carry_is_refused_before_anything_is_written(tmp_path):
    """maggied printed "a new state" and wrote journal.jsonl and decisions.sqlite before it
    found that the robot's wiring needs a player; switched back to the lab, it then refused
    "journal of scenario 'pet' ... run with --fresh". The world is checked first: one line,
    naming the configuration's line, and no state directory at all; the lab then starts."""
    config = write_config(tmp_path)
    lab = config.read_text()
    config.write_text(lab.replace("[maggied]\n", f'[maggied]\nscenario = "{GLASS}"\n', 1))
    done = run_to_end(config)
    assert done.returncode == 2
    line = next(n for n, text in enumerate(config.read_text().splitlines(), 1) if text.startswith("scenario"))
    assert f"{config}:{line}: scenario 'glass' ({GLASS}) has no [wiring] section" in done.stderr
    assert "wiring.places, wiring.actions (a skill for grasp" in done.stderr
    assert len(done.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "state").exists() and "a new state" not in done.stdout
    config.write_text(lab)
    done = run_to_end(config, "--hours", "0.05")
    assert done.returncode == 0 and "a new state" in done.stdout, done.stderr


def test_an_unknown_scenario_names_the_configuration_and_its_line(tmp_path):
    config = write_config(tmp_path)
    config.write_text(config.read_text().replace("[maggied]\n", '[maggied]\n\nscenario = "lab_nope"\n', 1))
    done = run_to_end(config)
    assert done.returncode == 2
    assert done.stderr.startswith(f"maggied: error: {config}:3: scenario: lab_nope: no such scenario")
    assert not (tmp_path / "state").exists()


def test_bare_maggied_writes_nothing_and_names_only_what_it_takes(tmp_path):
    """Bare ``maggied`` made /var/lib/maggie/{journal.jsonl,decisions.sqlite,maggied.lock} and
    /run/maggie, then said ``-i/-c on the command line``, which it rejects. Its defaults (here
    systemd's directories, pointed into the test's) stay untouched; the line names what it
    takes; ``--help`` says every default and points to the docs, not to a source file."""
    env = {**os.environ, "STATE_DIRECTORY": str(tmp_path / "state"),
           "RUNTIME_DIRECTORY": str(tmp_path / "run"), "CAN_INTERFACE": "", "CAN_CHANNEL": ""}
    env.pop("CAN_INTERFACE")
    env.pop("CAN_CHANNEL")
    if Path("/etc/maggie/maggied.toml").exists():
        pytest.skip("this machine has a maggied configuration of its own")
    done = maggied(cwd=tmp_path, env={**env, "HOME": str(tmp_path)})
    assert done.returncode == 2
    assert "no CAN bus is configured" in done.stderr and "[maggied.bus]" in done.stderr
    assert "-i/-c" not in done.stderr and len(done.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "state").exists() and not (tmp_path / "run").exists()
    assert maggied("-i", "slcan", cwd=tmp_path).returncode == 2        # (its options are its own)
    shown = maggied("--help", cwd=tmp_path).stdout
    assert "config.py" not in shown and "docs/service.md" in shown
    for default in ("/etc/maggie/maggied.toml", "/var/lib/maggie", "/run/maggie/control.sock", "else 1"):
        assert default in " ".join(shown.split()), default


def test_the_lockstep_run_of_a_world_the_boards_cannot_carry_writes_no_log(tmp_path, capsys):
    log = tmp_path / "decisions.sqlite"
    assert main(["run", "--scenario", str(GLASS), "--lockstep", "--hours", "0.1",
                 "--decision-log", str(log)]) == 2
    err = capsys.readouterr().err
    assert "has no [wiring] section" in err and len(err.strip().splitlines()) == 1
    assert not log.exists()


@pytest.mark.parametrize("command", [
    ["train", "--hours", "0.1", "--quiet", "-o"],
    ["scenario", "generate", "--family", "distractors", "--count", "1", "-o"],
    ["diagrams", "-o"],
    ["calibrate", "LOG", "-o"],
])
def test_o_refuses_a_file_that_exists_without_force(tmp_path, capsys, command):
    """``maggie train -o pet.toml`` replaced the user's scenario with an .npz and exited 0;
    ``scenario generate -o`` and ``calibrate -o`` too. Refused before any work, as export
    refuses; with --force, replaced."""
    from maggie_hw.service.state.decision_log import DecisionLog

    log = tmp_path / "decisions.sqlite"
    DecisionLog(log, "lab", policy="oql").close()
    mine = tmp_path / "pet.toml"
    mine.write_text("# the user's own world\n")
    argv = [str(log) if a == "LOG" else a for a in command] + [str(mine)]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert f"-o {mine}: exists" in err and "--force" in err and len(err.strip().splitlines()) == 1
    assert mine.read_text() == "# the user's own world\n"
    if command[0] != "calibrate":                  # (an empty log calibrates nothing)
        assert main(argv + ["--force"]) == 0
        assert mine.read_bytes() != b"# the user's own world\n"


def test_maggied_says_when_the_emulated_boards_keep_another_time(tmp_path):
    """maggied on the CAN bus (real time) with ``hardware-sim --time-scale 100`` at the other
    end learned a world running a hundred times too fast, and said nothing. The boards say
    their time scale: the status shows it and stderr says what is wrong."""
    from maggie_hw.cli.hardware_sim import UDP_GROUP
    from maggie_hw.service.doors.control_client import request

    from service_helpers import Daemon, wait_until

    group = UDP_GROUP.rsplit(".", 1)[0] + ".79"               # apart from the other tests' boards
    config = write_config(tmp_path, hardware='"can"', time_scale="1")
    config.write_text(config.read_text() + f'[maggied.bus]\ninterface = "udp_multicast"\n'
                                           f'channel = "{group}"\n')
    boards = subprocess.Popen([sys.executable, "-m", "maggie_hw.cli", "hardware-sim", "-i", "udp_multicast",
                               "-c", group, "--time-scale", "100"], stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True)
    d = Daemon(config)
    sock = tmp_path / "ctl.sock"
    try:
        d.wait_for("maggied ")
        def boards_scale():
            return request(sock, {"cmd": "status"})["status"].get("boards_time_scale")
        assert wait_until(lambda: boards_scale() == 100.0)
    finally:
        assert d.terminate() == 0
        boards.terminate()
        boards.wait(timeout=30)
    err = d.proc.stderr.read()
    assert "the emulated boards run at time scale 100, the robot at 1: every skill would last 0.01 times" \
        in err, err


@pytest.mark.parametrize("table, said", [
    ("[grid.drives.thrist]\nweight = [0.3, 0.4]\n", "grid.drives.thrist.weight: scenario 'lab' has no "
                                                    "drives.thrist (its drives: boredom, calm, energy)"),
    ("[grid.objects.player.actions.dnace]\nduration_s = [20, 30]\n",
     "grid.objects.player.actions.dnace.duration_s: scenario 'lab' has no objects.player.actions.dnace"),
])
def test_a_sweep_key_naming_what_the_scenario_has_not_is_said_at_its_line(tmp_path, capsys, table, said):
    """``[grid.drives.thrist]`` on line 10 was reported at line 9, under grid.personality.gamma,
    as "unknown motivation ...: None"."""
    spec = tmp_path / "typo.toml"
    spec.write_text('[sweep]\nscenarios = ["lab"]\npolicies = ["oql"]\nseeds = 2\n\n'
                    '[grid.personality]\ngamma = [0.6, 0.7]\n\n' + table)
    assert main(["sweep", str(spec)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith(f"maggie: error: {spec}:10: {said}") and len(err.splitlines()) == 1, err


@pytest.mark.parametrize("suffix", [".asc", ".log", ".mcap"])
def test_a_frame_log_run_ends_without_a_stray_line(tmp_path, suffix):
    """``maggie run --can-log`` ended with ``SentToo was not properly shut down`` (the bus that
    logs what the robot sends was never shut)."""
    log = tmp_path / f"frames{suffix}"
    done = subprocess.run([sys.executable, "-m", "maggie_hw.cli", "run", "--hours", "0.05", "--quiet",
                           "--can-log", str(log)], capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    assert log.stat().st_size > 0
    assert "not properly shut down" not in done.stderr, done.stderr
    assert [line for line in done.stderr.splitlines() if line.strip()] == \
        [line for line in done.stderr.splitlines() if line.startswith("maggie run: ")], done.stderr


def test_plot_marks_every_switch_of_phase_either_way(lab):
    """``maggie plot`` marked only the first switch to exploit: not an operator's switch back to
    explore, nor the exploit the service switched to by itself after that."""
    import matplotlib

    from maggie_hw.service.readers.plots import drives_figure, wellbeing_figure

    def row(t, phase):
        return {"time_s": t, "duration_s": 60.0, "wellbeing": 15.0, "wellbeing_after": 14.0, "phase": phase,
                "status": "succeeded", "reason": "", "drives": {"boredom": 1.0, "calm": 2.0, "energy": 0.0},
                "drives_after": {"boredom": 2.0, "calm": 3.0, "energy": 0.0}}
    phases = ["explore", "explore", "exploit", "exploit", "explore", "exploit", "exploit"]
    rows = [row(60.0 * k, p) for k, p in enumerate(phases)]
    for fig in (wellbeing_figure(rows, lab, "oql"), drives_figure(rows, lab)):
        ax = fig.axes[0]
        marks = [(line.get_gid(), line.get_xdata()[0]) for line in ax.get_lines()
                 if (line.get_gid() or "").startswith("phase:")]
        assert marks == [("phase:exploit", 2.0), ("phase:explore", 4.0), ("phase:exploit", 5.0)]
        labels = ax.get_legend_handles_labels()[1]
        assert labels.count("exploit starts") == 1 and labels.count("explore again") == 1
    # the operator switched back to explore (between the steps at 3 and 4 min), the service
    # switched to exploit by itself: the legend says whose each switch was
    fig = wellbeing_figure(rows, lab, "oql", switches=[(230.0, "explore")])
    labels = fig.axes[0].get_legend_handles_labels()[1]
    assert "explore again (the operator's)" in labels and "exploit starts" in labels
    assert "explore again" not in labels
    matplotlib.pyplot.close("all")


def test_an_operators_switch_of_phase_is_an_act_of_the_decision_log(tmp_path):
    """Who switched the phase was nowhere: the plot could not tell the operator's switch from
    the service's own. It is an act of the log now, with who asked and when."""
    from test_service_abuse import InProcessService

    from maggie_hw.service.doors.control_client import request
    from maggie_hw.service.readers.log_set import LogSet
    from maggie_hw.service.readers.plots import operator_switches

    svc = InProcessService(tmp_path)
    try:
        reply = request(svc.socket, {"cmd": "phase", "phase": "exploit", "by": "the test"})
        assert reply["phase"] == "exploit"
    finally:
        assert svc.stop() == 0
    with LogSet([tmp_path / "state"]) as log:
        acts = log.acts()
    phase = [a for a in acts if a["act"].startswith("phase ")]
    assert len(phase) == 1 and phase[0]["act"] == "phase exploit" and "the test" in phase[0]["by"]
    assert phase[0]["time_s"] is not None and operator_switches(acts) == [(phase[0]["time_s"], "exploit")]


def test_report_on_a_log_with_no_step_says_so(tmp_path, capsys):
    """``maggie report`` on an empty log printed an empty table and exited 0."""
    from maggie_hw.service.state.decision_log import DecisionLog

    log = tmp_path / "decisions.sqlite"
    DecisionLog(log, "lab", policy="oql").close()
    assert main(["report", str(log)]) == 2
    err = capsys.readouterr()
    assert err.out == "" and err.err.strip() == f"maggie: error: {log}: no step in it yet (a robot " \
        "that has not finished a skill): nothing to report"


def test_console_status_into_a_pipe_never_folds_a_name():
    """``maggie console status`` in a pipe wrapped the estimates' names mid-word (80 columns)."""
    import io

    from maggie_hw.ui.console import console_for, estimates_table

    key = "objects.player.actions.go_to_player.variation.failure_probability"
    piped = io.StringIO()
    console_for(piped).print(estimates_table([{"key": key, "unit": "", "prior": 0.0, "value": 0.031,
                                               "count": 100, "ci95": [0.01, 0.07]}]))
    assert any(key in line for line in piped.getvalue().splitlines()), piped.getvalue()


def test_scenario_describes_its_events_stimuli_and_targets(capsys):
    """``maggie scenario FILE`` showed no events, stimuli or level targets."""
    assert main(["scenario", "lab"]) == 0
    out = capsys.readouterr().out
    assert "action charge: from unplugged, 30 s, until battery >= 100" in out
    assert "stimulus: fun + 2 while music = listening" in out
    assert "stimulus: survival + 2 while dock = plugged" in out
    assert "event cd_ends: every 1200 s on average while music = listening: music -> not_listening, " \
        "player -> near_off" in out
