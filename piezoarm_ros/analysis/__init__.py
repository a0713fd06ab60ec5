"""Recorded runs read back from bags: their metrics, the report and the figures (no ROS)."""
