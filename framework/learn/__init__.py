"""Learning to emulate the planner: teacher datasets, networks, training, sequences and relabelling."""
