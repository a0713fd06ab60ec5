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
    from .common import ros_arguments_error

    argv = list(sys.argv if args is None else args)
    parser = argparse.ArgumentParser(prog="replay", description="Republish a recorded bag (like ros2 bag play).")
    add_arguments(parser)
    try:
        try:
            own = remove_ros_args(argv)
        except Exception as exc:  # noqa: BLE001 -- rcl refuses a bad --ros-args with a bare RCLError
            raise ros_arguments_error(exc) from None
        return run_from_args(parser.parse_args(own[1:]), ros_args=argv)
    except PiezoarmError as exc:
        print(f"replay: error: {exc}", file=sys.stderr)
        return exc.exit_code
    except BrokenPipeError:
        return 0


if __name__ == "__main__":
    raise SystemExit(main())
