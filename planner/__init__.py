"""planner: collision-free approach motions (Pinocchio, coal, OMPL, Ruckig) for a robot MJCF."""
