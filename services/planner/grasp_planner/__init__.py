"""grasp_planner: Ruckig trajectories for the SCARA arm and the whole pick on the bus."""
