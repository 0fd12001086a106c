"""The experience records a simulated run lived: what a model-based policy observed, in order."""

from __future__ import annotations

from maggie_hw.decision.model_based import ModelBasedPolicy
from maggie_hw.decision.observation import Experience
from maggie_hw.loop.experiment import RunResult, run_protocol
from maggie_hw.runs.registry import policy_factory
from maggie_hw.scenario import load_scenario
from maggie_hw.sim.env import SimEnv


def lived_run(world: str, told: str, hours: dict[str, float], seed: int = 3,
              policy: str = "model-based") -> tuple[RunResult, list[Experience]]:
    """A run of ``policy`` in ``world``, told ``told``, and every record its policy observed."""
    records: list[Experience] = []
    make = policy_factory(policy)

    def recording(scenario, seed_seq):
        made = make(scenario, seed_seq)
        # model-based remembers every record it observes (and replays them so); others observe
        name = "remember" if isinstance(made, ModelBasedPolicy) else "observe"
        inner = getattr(made, name)

        def keep(record: Experience) -> None:
            records.append(record)
            inner(record)
        setattr(made, name, keep)
        return made

    w = load_scenario(world)
    result = run_protocol(w, recording, seed, SimEnv(w), hours=hours, prior=load_scenario(told))
    return result, records


def lived(world: str, told: str, hours: float, seed: int = 3) -> list[Experience]:
    """The experience records of ``hours`` of model-based exploring ``world``, told ``told``."""
    return lived_run(world, told, {"explore": hours, "exploit": 0}, seed)[1]
