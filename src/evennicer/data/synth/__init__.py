"""Procedural Replica-like scenes with ground truth (meshes, trajectories, ray-cast renders)."""
