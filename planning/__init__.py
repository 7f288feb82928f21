"""Push primitives, arm motion (IK, ruckig trajectories) and target-configuration planning."""
