"""The simulated lab: the scenario's world in continuous time, one model, two ways in."""
