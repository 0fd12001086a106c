"""The lab assembled: the robot's stack on a bus, the emulated boards, the buses themselves.

This is where the pieces meet — drivers, the robot adapter and the lab's wiring on one
side, the emulated boards around the simulator's world on the other — for the entry points
(``maggie run``, ``maggied``, the HIL benchmarks) and the tests. Library code below it is
handed a bus and never opens one.
"""
