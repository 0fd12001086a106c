"""What ``simulate``, ``train`` and ``run`` share: the world and the prior loaded, the initial
tables checked against what the learner is told, progress in robot time, a decision log of
one run."""

from __future__ import annotations

from pathlib import Path

from maggie_hw.errors import ConfigError


def world_and_prior(args) -> tuple:
    """``--scenario`` (the world) and ``--prior`` (what the learner is told of it, if given),
    loaded and validated; the protocol checks that the prior has the world's structure."""
    from maggie_hw.scenario import load_scenario
    return load_scenario(args.scenario), (load_scenario(args.prior) if args.prior else None)


def _check_initial_tables(path: str, told, policies) -> None:
    """Fail at once, in one line, when the tables cannot start these policies (before any run)."""
    import numpy as np

    from maggie_hw.runs.registry import policy_factory

    for policy in policies:
        policy_factory(policy, path)(told, np.random.SeedSequence(0))


def _advance_in_robot_time(progress, scenario, with_phase: bool):
    """A step hook moving ``progress`` (in robot seconds) by each step, naming its skill."""
    last = [0.0]

    def on_step(step) -> None:
        name = scenario.actions[step.decision.action].name
        progress.advance(f"{step.phase} {name} {step.status}" if with_phase else f"{name} {step.status}",
                         step.after.time_s - last[0])
        last[0] = step.after.time_s
    return on_step


class _StepRecorder:
    """A decision log that a run writes its steps to (``on_step``); refuses an existing file."""

    def __init__(self, path: str, scenario, policy: str) -> None:

        from maggie_hw.service.state.decision_log import DecisionLog
        from maggie_hw.service.state.step_rows import StepRows

        if Path(path).exists():
            raise ConfigError(f"{path}: exists; a decision log is written afresh (remove it first)")
        self.rows = StepRows(scenario)
        self.log = DecisionLog(path, scenario.name, policy=policy)

    def record(self, step) -> None:
        self.log.record(self.rows.row(step, step.start.time_s))

    def __enter__(self) -> _StepRecorder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.log.close()

