"""What a new user meets in a first hour with the robot's software: the console's answers for
every policy, the messages of ``maggie run`` and ``maggied`` about what they were given, and
the words of a scenario's errors."""

from __future__ import annotations

import numpy as np
import pytest

from maggie_hw.decision.agent import Agent
from maggie_hw.errors import ConfigError
from maggie_hw.runs.registry import policy_factory
from maggie_hw.service.core.commands import qtable_dump
from maggie_hw.ui.console import plan_said


def agent_of(lab, policy: str) -> Agent:
    return Agent(lab, policy_factory(policy)(lab, np.random.SeedSequence(0)), np.random.default_rng(0))


def test_qtable_by_name_for_the_object_tables_and_one_clear_answer_for_the_others(lab):
    """``console qtable`` crashed on a flat robot ('str' object has no attribute 'items') and
    a model-based one: the service answered a note the client took for tables."""
    q = qtable_dump(agent_of(lab, "oql"))
    assert set(q) == {"player", "music", "dock"} and "go_to_player" in q["player"]["fun"]["far"]
    with pytest.raises(ConfigError, match="one table over whole perceived states"):
        qtable_dump(agent_of(lab, "flat"))
    with pytest.raises(ConfigError, match="model-based plans, it learns no Q-tables"):
        qtable_dump(agent_of(lab, "model-based"))


def test_a_loaded_plan_is_said_as_loaded():
    """After ``console load mb.npz`` the status said ``plan None in use since update 95, made
    from None skills``."""
    loaded = {"plan": {"version": None, "at": 95, "robot_s": 1.0, "made_from": None, "seconds": None,
                       "loaded_from": "mb.npz"}, "planning": False}
    assert plan_said(loaded) == "plan loaded from mb.npz at update 95"
    made = {"plan": {"version": 3, "at": 40, "made_from": 12, "loaded_from": None}, "planning": True}
    assert plan_said(made) == "plan 3 in use since update 40, made from 12 skills; planning"


def test_the_estimates_keep_their_names_at_80_columns():
    """At 80 columns or into a pipe every estimate was cut to ``objects.player.actions…``:
    33 rows that could not be told apart."""
    from rich.console import Console

    from maggie_hw.ui.console import estimates_table

    keys = ["objects.player.actions.go_to_player.duration_s", "objects.music.actions.dance.duration_s",
            "levels.battery.rates.charging.rate_per_s"]
    estimates = [{"key": k, "unit": "s", "prior": 30.0, "value": 31.2, "ci95": [29.0, 33.5], "count": 7}
                 for k in keys]
    console = Console(width=80, force_terminal=False)
    with console.capture() as captured:
        console.print(estimates_table(estimates))
    out = captured.get()
    assert "…" not in out and max(map(len, out.splitlines())) <= 80
    flat = "".join(line[:40].strip() for line in out.splitlines())        # the folded names, joined
    assert all(k in flat for k in keys)


@pytest.mark.parametrize("old, new, said", [
    ("mean_s = 1200", "mean_s = true", "expected a finite number, got true"),
    ('when = { dock = "plugged" }', 'when = { dock = "plugd" }', 'unknown state of object \'dock\': "plugd"'),
])
def test_a_scenarios_errors_speak_toml_not_python(old, new, said):
    """``got True`` (TOML writes ``true``), ``got None`` (the key is missing), ``unknown state
    of object 'window' 'opn'``: errors in the words of the file being written."""
    from maggie_hw.errors import ScenarioError

    from conftest import lab_variant

    with pytest.raises(ScenarioError) as error:
        lab_variant((old, new))
    assert said in str(error.value) and "True" not in str(error.value)


def test_a_missing_key_is_said_missing():
    from maggie_hw.errors import ScenarioError
    from maggie_hw.tomlfile import TomlChecker

    check = TomlChecker("[scenario]\nname = 'room'\n", "room.toml", ScenarioError)
    with pytest.raises(ScenarioError, match=r"scenario\.description.*the key is missing") as error:
        check.string({}, "description", "scenario")
    assert "None" not in str(error.value)


def test_boards_no_other_process_can_reach_are_refused_and_a_count_of_none_too(capsys):
    """``hardware-sim -i virtual`` served boards no other process could reach, without a word;
    ``scenario generate --count 0`` was accepted."""
    from maggie_hw.cli import main

    assert main(["hardware-sim", "-i", "virtual"]) == 2
    err = capsys.readouterr().err
    assert "virtual bus lives inside one process" in err and "udp_multicast" in err
    with pytest.raises(SystemExit) as refused:
        main(["scenario", "generate", "--family", "docks", "--count", "0"])
    assert refused.value.code == 2 and "expected a whole number >= 1, got 0" in capsys.readouterr().err


def test_the_first_scenario_of_the_docs_loads_and_runs(tmp_path, capsys):
    """Writing a first scenario from docs/scenarios.md took 8 rounds of errors: it did not
    name the required tables or keys. Its first scenario is one that loads and runs."""
    from pathlib import Path

    from maggie_hw.cli import main

    page = (Path(__file__).parent.parent / "docs" / "scenarios.md").read_text()
    block = page.split("<!-- scenario:first -->\n```toml\n", 1)[1]
    block = block.split("```\n<!-- /scenario:first -->", 1)[0]
    path = tmp_path / "room.toml"
    path.write_text(block)
    assert main(["scenario", str(path)]) == 0
    assert main(["simulate", "--scenario", str(path), "--explore-hours", "0.5", "--exploit-hours", "0.5",
                 "--json", "--quiet"]) == 0
    for table in ("[scenario]", "[wellbeing]", "[motivations]", "[drives.", "[objects."):
        assert table in block and f"`{table.rstrip('.')}" in page


def test_progress_says_what_a_unit_of_work_is(capsys):
    """``[12/1,320 work]`` never said what a unit of work was: robot-hours, weighted by what
    each policy costs to run."""
    from maggie_hw.cli import main

    assert main(["simulate", "--policy", "oql", "--seeds", "2", "--explore-hours", "0.5",
                 "--exploit-hours", "0.5", "--json"]) == 0
    err = capsys.readouterr().err
    assert "weighted robot-h]" in err and " work]" not in err
