"""The loop-side logic of the service: commands, pending writes, plan swaps, holds, status
and counters.

What the decision loop decides between two skills besides the skill itself. It touches the
state directory only through :mod:`maggie_hw.service.state`, and no socket at all: the doors
bring it requests and take away its status.
"""
