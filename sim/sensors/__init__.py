"""Simulated sensors: stereo, forward-looking sonar, LiDAR and camera, ray-cast against the world."""
