"""From a board to a joint-space plan: the iiwa's limits, the release-state NLP (Eq. 2) and its
worker processes, the ramp trajectories (trajectory kinds: mjxdart.modes), torque shaping, task-space
paths and the RRT to the start pose."""
