"""The closed loop in simulation time: the one control-step kernel, the batched in-process runner and
the references (trajectories) both sides sample."""
