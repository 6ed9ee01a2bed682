"""The planner's side: configuration-space maps and the teacher trajectories planned on them."""
