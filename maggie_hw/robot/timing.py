"""How a time-scaled robot's skills keep time: how late they end (``Lag``: the decision, the
update and the frames' round trip take wall time, which the scale multiplies into robot
time), and whether the boards keep the robot's time at all (``Pace``).
"""

from __future__ import annotations


class Lag:
    """How late fixed-length skills end, on average: the decision, the update and the frames'
    round trip take wall time, which a time-scaled clock multiplies into robot time."""

    DISTORTING = 0.01           # late by more than this share of a skill: results are distorted

    def __init__(self) -> None:
        self.skills = 0
        self.late_s = 0.0           # robot seconds, summed
        self.nominal_s = 0.0        # the skills' own durations, summed

    def add(self, late_s: float, nominal_s: float) -> None:
        self.skills += 1
        self.late_s += max(late_s, 0.0)     # early by a rounding (the manual clock): not late
        self.nominal_s += nominal_s

    @property
    def mean_s(self) -> float:
        return self.late_s / self.skills if self.skills else 0.0

    @property
    def fraction(self) -> float:
        """Late time per skill time."""
        return self.late_s / self.nominal_s if self.nominal_s else 0.0

    def report(self, scale: float) -> dict[str, float | int | bool]:
        return {"skills": self.skills, "robot_s": self.mean_s, "wall_ms": 1e3 * self.mean_s / scale,
                "fraction": self.fraction, "distorting": self.fraction > self.DISTORTING}


class Pace:
    """Whether the boards keep the robot's time: fixed-length skills that end in less than half
    their length, or pass their deadline, one after another, mean that the boards' clock runs
    at another time scale than the robot's (``hardware-sim --time-scale 1`` under ``maggie run
    --time-scale 1000``): every result of such a run is wrong. Real boards never dance for
    90 s in 45; on a time-scaled robot a run of deadlines is the same sign."""

    IN_A_ROW = 3
    EARLY = 0.5                 # of a skill's length
    JUDGED = 10                 # fixed-length skills looked at: a mismatch shows from the start,
                                # and a world whose skills vary is not judged on its bad luck later

    def __init__(self) -> None:
        self.early = 0
        self.overdue = 0
        self.seen = 0
        self.last: tuple[float, float] = (0.0, 0.0)     # nominal, took

    def add(self, nominal_s: float, took_s: float, succeeded: bool, deadline: bool) -> None:
        self.seen += 1
        if self.seen > self.JUDGED:
            return
        early = succeeded and took_s < self.EARLY * nominal_s
        self.early = self.early + 1 if early else 0
        self.overdue = self.overdue + 1 if deadline else 0
        self.last = (nominal_s, took_s)

    def problem(self, scale: float, boards_scale: float | None = None) -> str | None:
        """Why the boards' clock and the robot's disagree, or None. ``boards_scale``: the time
        scale emulated boards say they run at (None: real boards, which say nothing)."""
        if boards_scale is not None and abs(boards_scale / scale - 1.0) > 0.01:
            return (f"the emulated boards run at time scale {boards_scale:g}, the robot at {scale:g}: "
                    f"every skill would last {scale / boards_scale:.3g} times its length")
        nominal, took = self.last
        if self.early >= self.IN_A_ROW:
            return (f"{self.early} skills in a row ended early (the last, of {nominal:g} s, in "
                    f"{took:.3g} robot-s): the boards' clock runs faster than the robot's")
        if self.overdue >= self.IN_A_ROW and scale != 1.0:
            return (f"{self.overdue} skills in a row passed their deadline (the last, of {nominal:g} s, "
                    f"after {took:.3g} robot-s): the boards' clock runs slower than the robot's")
        return None
