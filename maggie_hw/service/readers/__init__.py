"""The readers of a robot's logs: log sets, the report, plots, calibrate, export, and the
channels the recordings and the live view share.

Only the command line (and the live view's channels) uses this room: nothing here runs in
the robot's loop.
"""
