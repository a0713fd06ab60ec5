"""The names and the step tag of the plant/controller protocol (no ROS: the bag analysis reads them too).

Topic names are relative to the node namespace (:data:`DEFAULT_NAMESPACE`) except ``/clock``
and ``/diagnostics``.

The step tag
------------
Every ``Float64MultiArray`` on ``state``, ``tip_state``, ``measurements``, ``state_estimate`` and
``piezo_voltages`` has two layout
dimensions: ``dim[0]`` describes ``data`` (its label names the fields, ``size = stride = len``),
``dim[1] = (label="step=K", size=1, stride=1)`` tags the message with the simulation step ``K``
(time ``t = K dt``) it belongs to; the layout stays a valid ``len x 1`` array for generic
consumers. ``K`` is written with :data:`STEP_DIGITS` digits so that every message of a topic has
the same CDR layout, which the nodes fill in place (rclpy's serializer does not clear alignment
padding: with a variable width, two identical runs differed in those bytes). The controller
copies the tag of the state it answers into its command; in lockstep the plant accepts exactly
one answer per step, in realtime the tag gives the round-trip time.
"""
from __future__ import annotations

from typing import Any

DEFAULT_NAMESPACE = "/piezoarm"
STATE_TOPIC = "state"
TIP_TOPIC = "tip_state"
JOINT_TOPIC = "joint_states"
VOLTAGE_TOPIC = "piezo_voltages"
APPLIED_TOPIC = "applied_voltages"
MEASUREMENTS_TOPIC = "measurements"
ESTIMATE_TOPIC = "state_estimate"
CLOCK_TOPIC = "/clock"
DIAGNOSTICS_TOPIC = "/diagnostics"

ARRAY_TYPE = "std_msgs/msg/Float64MultiArray"
CLOCK_TYPE = "rosgraph_msgs/msg/Clock"
STATE_LABEL = "X=[q,qdot]"
TIP_LABEL = "x,y,theta,vx,vy,omega"
STEP_PREFIX = "step="
STEP_DIGITS = 10
MODES = ("lockstep", "realtime")


def measurement_label(labels: tuple[str, ...] | list[str]) -> str:
    """The ``dim[0]`` label of ``measurements``: every entry's name (``SensorModel.labels``,
    e.g. ``encoder shoulder [rad]``), comma-separated, in the order of ``data``."""
    return ",".join(labels)


def estimate_label(n_modes: int) -> str:
    """The ``dim[0]`` label of ``state_estimate``: the modal coordinates ``ẑ = [η, η̇]`` of the
    ``n_modes`` designed modes, ``eta_1..eta_N,etadot_1..etadot_N``."""
    return ",".join([f"eta_{i}" for i in range(1, n_modes + 1)] + [f"etadot_{i}" for i in range(1, n_modes + 1)])


def format_step(step: int | None) -> str:
    """The ``dim[1]`` label tagging a message with simulation step ``step`` (None: untagged, "")."""
    return "" if step is None else f"{STEP_PREFIX}{step:0{STEP_DIGITS}d}"


def parse_step(label: str) -> int | None:
    """The step of a ``dim[1]`` label made by :func:`format_step`; None for any other label."""
    if not label.startswith(STEP_PREFIX):
        return None
    try:
        return int(label[len(STEP_PREFIX):])
    except ValueError:
        return None


def step_of(msg: Any) -> int | None:
    """The step tag of a ``Float64MultiArray`` (an rclpy message or a decoded bag record), or
    None if it has none (a third-party publisher)."""
    dims = msg.layout.dim
    return parse_step(dims[1].label) if len(dims) >= 2 else None
