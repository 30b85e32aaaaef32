"""Trials: the scene an object and a gripper make (cached), and the runner that steps candidates through the protocol on a simulator backend and decodes their trajectories."""
