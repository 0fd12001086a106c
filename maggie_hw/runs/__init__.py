"""Runs of the protocol by policy name: the one registry of policies (``registry``) and the
runners of one run and of many on the fast simulator (``many``), above the planner that
``model-based`` needs."""

from maggie_hw.runs.many import learning_curve, run_all, simulate
from maggie_hw.runs.registry import policy_factory, save_policy

__all__ = ["learning_curve", "policy_factory", "run_all", "save_policy", "simulate"]
