"""The ROS 2 plumbing the nodes share: QoS, the CDR wire, node parameters, diagnostics, the
input path, the spin loop and ``run_node``, graph queries, signals and libc calls.

Importing this package does not import rclpy; its modules do.
"""
