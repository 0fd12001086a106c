"""What the robot's loop hears between two pumps and says as a warning: a move the scenario
says cannot happen, boards on a clock other than the robot's, a board that changed state.

A board that flaps is said through ``tell`` (the daemon's ``Refusals`` for the boards: once a
minute per board and state, with the count since); the boards coming up at the start are not
news.
"""

from __future__ import annotations

import logging
from collections.abc import Callable

from maggie_hw.robot.env import RobotEnv

logger = logging.getLogger(__name__)


class RobotNews:
    """The robot's news, said once each: call :meth:`say` at every pump."""

    def __init__(self, tell: Callable[[str, str], None]) -> None:
        self.tell = tell                            # a board's (kind, detail), rate-limited there
        self.tell_boards = False                    # set once the boards are up
        self.boards_scale: float | None = None      # the emulated boards' clock, once judged

    def say(self, env: RobotEnv) -> None:
        for surprise in env.surprises.take_new():
            logger.warning(f"the world did what the scenario says it cannot: {surprise} (at robot time "
                           f"{env.time_s:.0f} s; counted in the status and the decision log)")
        boards_scale = env.drivers.monitor.boards_scale
        if boards_scale is not None and boards_scale != self.boards_scale:
            self.boards_scale = boards_scale
            if (problem := env.pace.problem(env.clock.scale, boards_scale)) is not None:
                logger.warning(f"{problem}: what it learns is of a world at the wrong speed; give the "
                               "emulated boards maggied's time scale")
        while env.board_news:                           # a board that changed, used or not
            news = env.board_news.popleft()
            if self.tell_boards:
                self.tell(f"{news.board} {news.state}", news.detail)
