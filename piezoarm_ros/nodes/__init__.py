"""The ROS 2 nodes of piezoarm_ros: ``plant``, ``controller`` and ``recorder``.

Each module has one Node subclass and a ``main(args=None)`` (the console script of the same
name, in ``lib/piezoarm_ros``); shared helpers are in :mod:`piezoarm_ros.nodes.common`.
Importing this package does not import rclpy.
"""

PLANT_RUNNING = "peers matched: running"
"""What the plant logs when its run starts (step 0); the launcher watches its output for it."""
