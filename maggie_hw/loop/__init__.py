"""What every world shares: the environment contract, the step, the protocol and its metrics.

The fast simulator and the robot stack over CAN both satisfy :class:`Environment`; the
protocol runner and the service loop both call :func:`take_step`, so the rule of what is
learned from lives in one place. Nothing here knows which world it is driving.
"""

from maggie_hw.loop.environment import Environment, StepInfo
from maggie_hw.loop.experiment import RunResult, run_phase, run_protocol, seeds_for
from maggie_hw.loop.metrics import PhaseMetrics
from maggie_hw.loop.outcomes import CANCELED, FAILED, LEARNED_FROM, REJECTED, SUCCEEDED
from maggie_hw.loop.step import Step, StepHook, take_step

__all__ = ["CANCELED", "FAILED", "LEARNED_FROM", "REJECTED", "SUCCEEDED", "Environment",
           "PhaseMetrics", "RunResult", "Step", "StepHook", "StepInfo", "run_phase", "run_protocol",
           "seeds_for", "take_step"]
