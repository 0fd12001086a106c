"""State machines (transitions): one per scenario object, one per skill run."""

from maggie_hw.fsm.objects import ObjectMachines
from maggie_hw.fsm.skill import SkillRun

__all__ = ["ObjectMachines", "SkillRun"]
