"""Launching a run: the ROS domain lease, the DDS profile, process supervision and ``sim``."""
