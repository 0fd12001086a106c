"""Why the service starts no skill now, worked out in one place for the loop and the status.

The holds the service keeps by itself, most pressing first: the state cannot be written (the
update and its row wait), model-based has no plan it could write, the bus is being reopened,
a board is not ready. The operator's own — the e-stop, a pause — come on top of these
(``Service._state``). A plan that could not be written while the robot has one is a problem
the status names, but no hold: the robot goes on with the plan it has.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from enum import StrEnum

from maggie_hw.assembly.link import UP, BusLink
from maggie_hw.drivers.events import READY
from maggie_hw.errors import StateWriteError


class ServiceState(StrEnum):
    """The status's ``state``, one name for every door, the console and the metrics: what the
    robot does now, or what keeps it from starting a skill (most pressing first)."""

    STARTING = "starting"
    ESTOP = "estop"
    FIRST_PLAN = "making the first plan"
    DISK_FULL = "disk full"
    NOT_WRITABLE = "state not writable"
    BUS_DOWN = "bus down"
    WAITING_FOR_BOARDS = "waiting for boards"
    PAUSING = "pausing"
    PAUSED = "paused"
    RUNNING = "running"


HELD = tuple(s for s in ServiceState if s not in (ServiceState.STARTING, ServiceState.RUNNING))
DISK_FULL, NOT_WRITABLE = ServiceState.DISK_FULL, ServiceState.NOT_WRITABLE
BUS_DOWN, WAITING_FOR_BOARDS = ServiceState.BUS_DOWN, ServiceState.WAITING_FOR_BOARDS
FIRST_PLAN = ServiceState.FIRST_PLAN


@dataclass(frozen=True)
class Hold:
    state: ServiceState     # what the status says (``state``)
    problem: str            # in words (``problem``)
    stops: bool = True      # whether it keeps the next skill from starting


def write_state(error: StateWriteError) -> ServiceState:
    return DISK_FULL if error.disk_full else NOT_WRITABLE


def holds(write_error: StateWriteError | None, plan_error: StateWriteError | None, has_plan: bool,
          link: BusLink | None, health: Mapping[str, str] | None) -> list[Hold]:
    """Every reason, most pressing first, with what the status says of each."""
    out = []
    if write_error is not None:
        out.append(Hold(write_state(write_error), str(write_error)))
    if plan_error is not None:
        out.append(Hold(write_state(plan_error), f"plan not written: {plan_error}", stops=not has_plan))
    if link is not None and link.state != UP:
        out.append(Hold(BUS_DOWN, f"bus down: {link.last_error} (tries {link.attempts})"))
    waiting = [f"{b} {h}" for b, h in (health or {}).items() if h != READY]
    if waiting:
        out.append(Hold(WAITING_FOR_BOARDS, "boards not ready: " + ", ".join(waiting)))
    return out


def first_stop(found: list[Hold]) -> Hold | None:
    """The hold that keeps the next skill from starting, if one does."""
    return next((h for h in found if h.stops), None)


def service_state(estop: bool, first_plan: bool, found: list[Hold], paused: bool,
                  holding: bool) -> ServiceState:
    """The status's ``state``: estop; making the first plan; disk full (or state not
    writable), bus down, waiting for boards — holds the service keeps by itself; pausing until
    the running skill has ended, then paused; running. Never running while a board is not
    ready."""
    if estop:
        return ServiceState.ESTOP
    if first_plan:
        return FIRST_PLAN
    if (hold := first_stop(found)) is not None:
        return hold.state
    if paused:
        return ServiceState.PAUSED if holding else ServiceState.PAUSING
    return ServiceState.RUNNING
