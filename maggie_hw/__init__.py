"""maggie-hw: motivated, self-taught action selection for the social robot Maggie.

The package reads a scenario (objects, states, actions, drives) from data, learns by
Object Q-Learning which skill keeps the robot's wellbeing high, and runs the same decision
loop against a fast simulated lab or against the robot's boards over CAN.
"""

from maggie_hw.errors import MaggieError

__all__ = ["MaggieError", "__version__"]
__version__ = "0.2.0"
