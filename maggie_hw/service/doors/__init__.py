"""The service's doors: every way in from outside the robot process's own loop.

Two kinds, in two processes. The robot process serves the operator's Unix sockets itself —
the control socket (``control``) and the e-stop's datagram socket (``estop``) — because an
operator must reach the robot whatever else happens on its PC. The doors process
(``process``), started and watched by the robot, serves everything a crowd can reach: the
dashboard (``dashboard`` on a ``web_door``), Prometheus' ``metrics`` and Foxglove
(``foxglove_live`` behind ``foxglove_front``), fed one way by the robot through a bounded
``channel``. ``limits`` is what each door may take and how a refusal is said.
"""
