"""The robot side: drivers assembled on a bus, perception, skills and the robot adapter."""
