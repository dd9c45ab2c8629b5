"""Trajectories domain."""
