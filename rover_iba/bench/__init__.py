"""The offline benchmark: planners and the simulated vehicle in lockstep, in-process."""
