"""What every world shares: the environment contract, the step and the protocol.

The fast simulator and the robot stack over CAN both satisfy :class:`Environment`; the
protocol runner and the service loop both call :func:`take_step`, so the rule of what is
learned from lives in one place. Nothing here knows which world it is driving. The words it
speaks (outcomes, metrics, seeds) are ``maggie_hw.vocabulary``'s.
"""

from maggie_hw.loop.environment import Environment, StepInfo
from maggie_hw.loop.experiment import RunResult, run_phase, run_protocol, told_of
from maggie_hw.loop.step import Step, StepHook, take_step

__all__ = ["Environment", "RunResult", "Step", "StepHook", "StepInfo", "run_phase", "run_protocol",
           "take_step", "told_of"]
