"""``replay``: the bag player as a node executable (``ros2 run piezoarm_ros replay BAG ...``).

The same player as ``piezoarm replay`` (:mod:`piezoarm_ros.tools.replay`, where the options,
the timing and the lockstep protocol are documented); ROS arguments after ``--ros-args`` (e.g.
``-r /piezoarm/state:=/other/state``, ``--log-level``) go to ``rclpy.init``. A bad bag or bad
options give one line on stderr and exit code 2; SIGINT and SIGTERM end the playback with 0.
"""
from __future__ import annotations

import argparse
import sys

from ..errors import PiezoarmError


def main(args: list[str] | None = None) -> int:
    """Console script ``replay``."""
    from rclpy.utilities import remove_ros_args

    from ..tools.replay import add_arguments, run_from_args

    argv = list(sys.argv if args is None else args)
    parser = argparse.ArgumentParser(prog="replay", description="Republish a recorded bag (like ros2 bag play).")
    add_arguments(parser)
    parsed = parser.parse_args(remove_ros_args(argv)[1:])
    try:
        return run_from_args(parsed, ros_args=argv)
    except PiezoarmError as exc:
        print(f"replay: error: {exc}", file=sys.stderr)
        return exc.exit_code
    except BrokenPipeError:
        return 0


if __name__ == "__main__":
    raise SystemExit(main())
