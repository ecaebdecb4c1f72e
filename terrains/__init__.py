"""Terrain builders (trimesh) and what the simulator adds for each."""
