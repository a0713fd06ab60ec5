"""What the plant, controller and recorder nodes share.

- **Parameters**: each node declares its parameters once, from a frozen dataclass whose fields
  carry the documentation, range and choices (:func:`param`); :func:`declare_params` declares
  them with descriptors, reads and validates them and returns one typed object. A bad value is
  a :class:`~piezoarm_ros.errors.ConfigError` naming the parameter.
- **QoS** (:func:`stream_qos`, :data:`DIAGNOSTICS_QOS`, :func:`offered_to_bag_qos`).
- **Messages**: ``Float64MultiArray`` layouts and the step tag of the lockstep protocol
  (:func:`float_array`, :func:`set_step`, :func:`step_of`), fast filling of ``data``
  (:func:`as_doubles`), diagnostics (:func:`diagnostic_status`); the per-step messages as CDR
  bytes of fixed layouts (:class:`ArrayWire`, :class:`JointStateWire`, :class:`ClockWire`:
  about 1 µs to encode or decode instead of 10-15 µs through message objects, zero padding),
  published and subscribed raw; 64-byte-aligned buffers for the matrix-vector products
  (:func:`aligned_empty`), so that a lockstep run is the same bytes on every run.
- **Bookkeeping**: :class:`FaultCounter` (rate-limited warnings naming the fault),
  :class:`Histogram` (O(1) latency statistics for the realtime loop).
- **Running**: :class:`PiezoNode` (a Node that can ask to stop with an exit code, has a
  deadline for the realtime tick, publishes through a full KEEP_ALL history by waiting) and
  :func:`run_node`, the ``main()`` of every node in the demo_nodes_py style, with SIGINT and
  SIGTERM ending it cleanly. The loop (:func:`spin_until_deadline`) takes the per-step inputs
  itself (:class:`DirectSubscription`, :class:`DirectInputs`: rcl subscriptions of the node
  outside the executor, an rcl wait set to block on) and runs
  ``rclpy.experimental.EventsExecutor`` with ``spin_once`` every 5 ms for the rest (timers,
  parameter services); its ``spin()`` in the 7.1.x wheels busy-loops, delivers nothing and
  ignores SIGTERM. :func:`release_free_memory` hands freed heap pages back to the OS.

The step tag
------------
Every ``Float64MultiArray`` on ``state``, ``tip_state`` and ``piezo_voltages`` has two layout
dimensions: ``dim[0]`` describes ``data`` (its label names the fields, ``size = stride = len``),
``dim[1] = (label="step=K", size=1, stride=1)`` tags the message with the simulation step ``K``
it belongs to (the layout stays a valid ``len x 1`` array for generic consumers). ``K`` is
written with 10 digits (``step=0000000042``): every message of a topic then has the same CDR
layout, which the nodes fill in place (:class:`ArrayWire`). (With a variable width, rclpy's
serializer, which does not clear alignment padding, left bytes of differently laid-out earlier
messages in the padding, and two identical runs differed in those bytes.) The controller
copies the tag of the state it answers into its command. In lockstep the plant uses it to
accept exactly one answer per step (a stale or repeated answer is rejected and counted); in
realtime it gives the round-trip time and tells late answers.
"""
from __future__ import annotations

import array
import dataclasses
import importlib
import math
import re
import signal
import struct
import sys
import time
import typing
from collections.abc import Callable
from dataclasses import field
from typing import Any, TypeVar

import numpy as np
import rclpy
import rclpy.logging
from diagnostic_msgs.msg import DiagnosticStatus, KeyValue
from rcl_interfaces.msg import ParameterDescriptor, ParameterType
from rclpy.context import Context
from rclpy.duration import Duration
from rclpy.exceptions import ParameterException, ParameterUninitializedException
from rclpy.executors import ExternalShutdownException
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message
from rclpy.signals import SignalHandlerOptions
from std_msgs.msg import Float64MultiArray, MultiArrayDimension

from ..core.config import Config, load_config
from ..core.model import Model, build_model
from ..errors import ConfigError, MessageError, PiezoarmError

DEFAULT_NAMESPACE = "/piezoarm"
PUBLISH_GIVE_UP_S = 60.0
"""How long a node retries a publish blocked by a reader that stopped acknowledging (s)."""
# Topic names, relative to the node namespace except the two global ones.
STATE_TOPIC = "state"
TIP_TOPIC = "tip_state"
JOINT_TOPIC = "joint_states"
VOLTAGE_TOPIC = "piezo_voltages"
APPLIED_TOPIC = "applied_voltages"
CLOCK_TOPIC = "/clock"
DIAGNOSTICS_TOPIC = "/diagnostics"

STATE_LABEL = "X=[q,qdot]"
TIP_LABEL = "x,y,theta,vx,vy,omega"
STEP_PREFIX = "step="
STEP_DIGITS = 10
MODES = ("lockstep", "realtime")

T = TypeVar("T")


RCLError = _rclpy.RCLError

# --------------------------------------------------------------------------- parameters

def param(doc: str, default: Any, *, lo: float | None = None, hi: float | None = None,
          choices: tuple[str, ...] | None = None, dynamic: bool = False) -> Any:
    """A node parameter: a dataclass field carrying its documentation and constraints.

    ``dynamic`` parameters may be changed while the node runs (the node handles the change);
    all others are read-only once declared.
    """
    meta = {"doc": doc, "lo": lo, "hi": hi, "choices": choices, "dynamic": dynamic}
    if isinstance(default, (list, tuple)):
        return field(default=tuple(default), metadata=meta)
    return field(default=default, metadata=meta)


_ROS_TYPES = {bool: ParameterType.PARAMETER_BOOL, str: ParameterType.PARAMETER_STRING}
"""Declared with a fixed type; numbers are declared with dynamic typing (so that ``2`` is a valid
float) and checked by :func:`check_param`."""


def _constraints(meta: dict[str, Any]) -> str:
    parts = []
    if meta["choices"]:
        parts.append("one of " + ", ".join(meta["choices"]))
    if meta["lo"] is not None:
        parts.append(f">= {meta['lo']:g}")
    if meta["hi"] is not None:
        parts.append(f"<= {meta['hi']:g}")
    return "; ".join(parts)


def check_param(name: str, value: Any, tp: Any, meta: dict[str, Any]) -> Any:
    """Validate one parameter value against its declared type and constraints.

    Integers are accepted for float parameters (``-p duration_s:=2``). Raises
    :class:`ConfigError` naming the parameter.
    """
    allowed = _constraints(meta)
    kind = {bool: "true or false", int: "an integer", float: "a number", str: "a string"}.get(tp, "a list of strings")

    def bad() -> ConfigError:
        return ConfigError(f"parameter {name}: {value!r} is not allowed (allowed: {kind}"
                           f"{', ' + allowed if allowed else ''})")

    if tp is bool:
        if not isinstance(value, bool):
            raise bad()
    elif tp is str:
        if not isinstance(value, str) or (meta["choices"] and value not in meta["choices"]):
            raise bad()
    elif tp in (int, float):
        if isinstance(value, bool) or not isinstance(value, (int, float)) or (tp is int and not isinstance(value, int)):
            raise bad()
        value = tp(value)
        if not math.isfinite(value):
            raise bad()
        if (meta["lo"] is not None and value < meta["lo"]) or (meta["hi"] is not None and value > meta["hi"]):
            raise bad()
    else:  # tuple[str, ...]
        if not isinstance(value, (list, tuple)) or not all(isinstance(v, str) for v in value):
            raise bad()
        value = tuple(value)
    return value


def declare_params(node: Node, cls: type[T]) -> T:
    """Declare the parameters of dataclass ``cls`` on ``node`` and return their validated values.

    Each field becomes one parameter (name, default, description and constraints from the
    field); overrides come from ``--ros-args -p`` and ``--params-file``. Raises
    :class:`ConfigError` on a value of the wrong type or out of range.
    """
    hints = typing.get_type_hints(cls)
    values: dict[str, Any] = {}
    for f in dataclasses.fields(cls):  # type: ignore[arg-type]
        tp, meta = hints[f.name], f.metadata
        descriptor = ParameterDescriptor(
            description=meta["doc"], additional_constraints=_constraints(meta),
            read_only=not meta["dynamic"], dynamic_typing=tp in (int, float),
        )
        try:
            if tp in (bool, str, int, float):
                descriptor.type = _ROS_TYPES.get(tp, ParameterType.PARAMETER_NOT_SET)
                value = node.declare_parameter(f.name, f.default, descriptor).value
            else:
                descriptor.type = ParameterType.PARAMETER_STRING_ARRAY
                try:
                    value = node.declare_parameter(f.name, Parameter.Type.STRING_ARRAY, descriptor).value
                except ParameterUninitializedException:
                    value = None
                value = f.default if value is None else value
        except ParameterException as exc:
            raise ConfigError(f"parameter {f.name}: {exc}") from None
        values[f.name] = check_param(f.name, value, tp, meta)
    return cls(**values)


def load_model(path: str) -> tuple[Config, Model]:
    """Load and build the model of a configuration file; :class:`ConfigError` if it is bad."""
    if not path:
        raise ConfigError("parameter config: not set (pass -p config:=PATH/TO/testbed.yaml)")
    cfg = load_config(path)
    return cfg, build_model(cfg)


# --------------------------------------------------------------------------- QoS

def stream_qos(mode: str, *, depth: int = 1000, subscriber_newest: bool = False) -> QoSProfile:
    """QoS of the per-step topics (``state``, ``tip_state``, ``joint_states``, ``piezo_voltages``,
    ``/clock``). Publishers are always RELIABLE and VOLATILE.

    - lockstep: KEEP_ALL on both sides: nothing is ever dropped; a slow reader (the recorder)
      slows the run down instead of losing messages.
    - realtime: publishers KEEP_LAST ``depth`` (they never block the loop; a reader more than
      ``depth`` messages behind loses the oldest). ``subscriber_newest=True`` gives the loop's
      own readers (the controller's ``state``, the plant's ``piezo_voltages``): BEST_EFFORT
      KEEP_LAST 1, always the newest message and never a stall waiting for the repair of a lost
      one (the next message supersedes it a period later); the recorder's readers stay
      RELIABLE.
    """
    if mode == "lockstep":
        return QoSProfile(history=HistoryPolicy.KEEP_ALL, depth=depth,
                          reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)
    if subscriber_newest:
        return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                          reliability=ReliabilityPolicy.BEST_EFFORT, durability=DurabilityPolicy.VOLATILE)
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth,
                      reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)


DIAGNOSTICS_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                             reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)


def offered_to_bag_qos(qos: QoSProfile) -> Any:
    """The bag's :class:`~piezoarm_ros.bag.QosProfile` for a publisher's offered QoS.

    DDS discovery does not carry history and depth (rmw reports UNKNOWN, 0): those are stored
    as ``keep_last`` 10, which is also what rosbag2's player uses; reliability and durability
    are the offered ones.
    """
    from ..bag import QosProfile

    if qos.history == HistoryPolicy.KEEP_ALL:
        history, depth = "keep_all", 0
    elif qos.history == HistoryPolicy.KEEP_LAST and qos.depth > 0:
        history, depth = "keep_last", int(qos.depth)
    else:
        history, depth = "keep_last", 10
    reliability = "best_effort" if qos.reliability == ReliabilityPolicy.BEST_EFFORT else "reliable"
    durability = "transient_local" if qos.durability == DurabilityPolicy.TRANSIENT_LOCAL else "volatile"
    return QosProfile(history=history, depth=depth, reliability=reliability, durability=durability)


def subscriber_qos_for(offered: QoSProfile) -> QoSProfile:
    """A recorder's subscription QoS matching an offered one: its reliability and durability,
    KEEP_ALL so that nothing that arrived is dropped."""
    reliability = (ReliabilityPolicy.BEST_EFFORT if offered.reliability == ReliabilityPolicy.BEST_EFFORT
                   else ReliabilityPolicy.RELIABLE)
    durability = (DurabilityPolicy.TRANSIENT_LOCAL if offered.durability == DurabilityPolicy.TRANSIENT_LOCAL
                  else DurabilityPolicy.VOLATILE)
    return QoSProfile(history=HistoryPolicy.KEEP_ALL, depth=1000, reliability=reliability, durability=durability)


# --------------------------------------------------------------------------- messages

ALIGN_BYTES = 64


def aligned_empty(shape: int | tuple[int, ...]) -> np.ndarray:
    """An uninitialised float64 array whose data start on a 64-byte boundary.

    BLAS kernels pick their vector path by the alignment of their operands, so the last bit of
    ``A @ x`` can depend on where ``x`` happens to lie in memory. The nodes keep every operand
    of their matrix-vector products in such buffers, so that a lockstep run gives the same
    bytes on every run.
    """
    count = int(np.prod(shape))
    raw = np.empty(count * 8 + ALIGN_BYTES, dtype=np.uint8)
    start = (-raw.ctypes.data) % ALIGN_BYTES
    return raw[start : start + count * 8].view(np.float64).reshape(shape)


def aligned(a: np.ndarray) -> np.ndarray:
    """A 64-byte-aligned C-contiguous float64 copy of ``a`` (see :func:`aligned_empty`)."""
    out = aligned_empty(np.shape(a))
    out[...] = a
    return out


def as_doubles(x: np.ndarray) -> array.array:
    """A float64 vector as ``array.array('d')``, the fast way into a message's ``data``
    (about 0.7 µs for 76 values, against 3.7 µs for ``tolist()``)."""
    out = array.array("d")
    out.frombytes(np.ascontiguousarray(x, dtype=np.float64).tobytes())
    return out


def float_array(label: str, size: int) -> Float64MultiArray:
    """An empty ``Float64MultiArray`` with the layout ``[(label, size, size), ("", 1, 1)]`` (the
    second dimension takes the step tag, :func:`set_step`)."""
    msg = Float64MultiArray()
    msg.layout.dim = [MultiArrayDimension(label=label, size=size, stride=size),
                      MultiArrayDimension(label="", size=1, stride=1)]
    msg.layout.data_offset = 0
    return msg


def set_step(msg: Float64MultiArray, step: int | None) -> None:
    """Tag a message made by :func:`float_array` with simulation step ``step`` (None: untagged,
    an empty label)."""
    msg.layout.dim[1].label = "" if step is None else f"{STEP_PREFIX}{step:0{STEP_DIGITS}d}"


def step_of(msg: Float64MultiArray) -> int | None:
    """The step tag of a message, or None if it has none (a third-party publisher)."""
    dims = msg.layout.dim
    if len(dims) < 2:
        return None
    label = dims[1].label
    if not label.startswith(STEP_PREFIX):
        return None
    try:
        return int(label[len(STEP_PREFIX):])
    except ValueError:
        return None


# --------------------------------------------------------------------------- the wire (CDR)

class _Cdr:
    """A minimal little-endian plain-CDR (XCDR1) writer for the fixed layouts below.

    Alignment is relative to the end of the 4-byte encapsulation header; padding is zero, so
    equal values give equal bytes on every run. Each layout is checked against rclpy's own
    deserializer when its wire is built (:func:`_self_check`).
    """

    def __init__(self) -> None:
        self.buf = bytearray(b"\x00\x01\x00\x00")  # CDR_LE, no options

    def _align(self, n: int) -> None:
        self.buf += bytes((-(len(self.buf) - 4)) % n)

    def u32(self, value: int) -> int:
        self._align(4)
        at = len(self.buf)
        self.buf += struct.pack("<I", value)
        return at

    def i32(self, value: int) -> int:
        self._align(4)
        at = len(self.buf)
        self.buf += struct.pack("<i", value)
        return at

    def string(self, text: str) -> int:
        raw = text.encode() + b"\x00"
        self.u32(len(raw))
        at = len(self.buf)
        self.buf += raw
        return at

    def doubles(self, values: np.ndarray) -> int:
        """A ``sequence<float64>``; the offset of its first value."""
        self.u32(len(values))
        self._align(8)
        at = len(self.buf)
        self.buf += np.asarray(values, dtype="<f8").tobytes()
        return at


def _self_check(wire_bytes: bytes, msg_type: type, expected: Any) -> None:
    """rclpy must read our bytes back as ``expected`` (a programming error otherwise)."""
    got = deserialize_message(wire_bytes, msg_type)
    if got != expected:
        raise RuntimeError(f"CDR layout of {msg_type.__name__} disagrees with rclpy: {got} != {expected}")


class ArrayWire:
    """``Float64MultiArray`` messages of one layout (:func:`float_array` with a step tag) as CDR.

    :meth:`encode` writes the 10 tag digits and the doubles into a pre-built message (about
    1 µs, against about 15 µs for filling a message object and letting rclpy convert it);
    :meth:`decode` reads a message of exactly this layout with ``np.frombuffer`` and falls back
    to rclpy's deserializer for any other (e.g. a third-party publisher's).
    """

    def __init__(self, label: str, size: int) -> None:
        self.size = size
        cdr = _Cdr()
        cdr.u32(2)
        cdr.string(label)
        cdr.u32(size)
        cdr.u32(size)
        self._tag_at = cdr.string(f"{STEP_PREFIX}{0:0{STEP_DIGITS}d}") + len(STEP_PREFIX)
        cdr.u32(1)
        cdr.u32(1)
        cdr.u32(0)
        self._data_at = cdr.doubles(np.zeros(size))
        self._buf = cdr.buf
        self._head = bytes(self._buf[: self._tag_at])
        self._mid = bytes(self._buf[self._tag_at + STEP_DIGITS : self._data_at])
        self._len = len(self._buf)
        probe = np.arange(size, dtype=float) + 0.5
        expected = float_array(label, size)
        set_step(expected, 1234567)
        expected.data = as_doubles(probe)
        _self_check(self.encode(1234567, probe), Float64MultiArray, expected)

    def encode(self, step: int, values: np.ndarray) -> bytes:
        """The CDR bytes of the message tagged ``step`` holding ``values`` (``size`` float64)."""
        buf = self._buf
        buf[self._tag_at : self._tag_at + STEP_DIGITS] = b"%010d" % step
        buf[self._data_at :] = np.ascontiguousarray(values, dtype="<f8").tobytes()
        return bytes(buf)

    def decode(self, data: bytes) -> tuple[int | None, np.ndarray]:
        """``(step tag or None, values)`` of a serialized Float64MultiArray (any layout).

        Raises :class:`~piezoarm_ros.errors.MessageError` if the bytes are not a
        Float64MultiArray.
        """
        t, d = self._tag_at, self._data_at
        if (len(data) == self._len and data[:t] == self._head and data[t + STEP_DIGITS : d] == self._mid
                and data[t : t + STEP_DIGITS].isdigit()):
            return int(data[t : t + STEP_DIGITS]), np.frombuffer(data, dtype="<f8", count=self.size, offset=d)
        try:
            msg = deserialize_message(data, Float64MultiArray)
        except Exception as exc:  # noqa: BLE001 -- rclpy raises bare exceptions on bad bytes
            raise MessageError(f"not a Float64MultiArray ({exc})") from None
        return step_of(msg), np.asarray(msg.data, dtype=np.float64)


class JointStateWire:
    """``sensor_msgs/JointState`` of fixed joint names and ``frame_id`` as CDR (see :class:`ArrayWire`)."""

    def __init__(self, names: tuple[str, ...], frame_id: str) -> None:
        n = len(names)
        cdr = _Cdr()
        self._sec_at = cdr.i32(0)
        self._nsec_at = cdr.u32(0)
        cdr.string(frame_id)
        cdr.u32(n)
        for name in names:
            cdr.string(name)
        self._at = [cdr.doubles(np.zeros(n)) for _ in range(3)]
        self._n = n
        self._buf = cdr.buf
        from sensor_msgs.msg import JointState

        expected = JointState()
        expected.header.stamp.sec, expected.header.stamp.nanosec = 12, 345
        expected.header.frame_id = frame_id
        expected.name = list(names)
        expected.position, expected.velocity, expected.effort = (as_doubles(np.arange(n) + i) for i in range(3))
        _self_check(self.encode(12, 345, *(np.arange(n) + i for i in range(3))), JointState, expected)

    def encode(self, sec: int, nanosec: int, position: np.ndarray, velocity: np.ndarray, effort: np.ndarray) -> bytes:
        """The CDR bytes of one joint state stamped ``sec``, ``nanosec``."""
        buf, n8 = self._buf, 8 * self._n
        struct.pack_into("<iI", buf, self._sec_at, sec, nanosec)
        for at, values in zip(self._at, (position, velocity, effort)):
            buf[at : at + n8] = np.ascontiguousarray(values, dtype="<f8").tobytes()
        return bytes(buf)


class ClockWire:
    """``rosgraph_msgs/Clock`` as CDR."""

    def __init__(self) -> None:
        cdr = _Cdr()
        cdr.i32(0)
        cdr.u32(0)
        self._buf = cdr.buf
        from rosgraph_msgs.msg import Clock

        expected = Clock()
        expected.clock.sec, expected.clock.nanosec = 7, 8
        _self_check(self.encode(7, 8), Clock, expected)

    def encode(self, sec: int, nanosec: int) -> bytes:
        struct.pack_into("<iI", self._buf, 4, sec, nanosec)
        return bytes(self._buf)


def stamp(ns: int) -> tuple[int, int]:
    """``(sec, nanosec)`` of a time in integer nanoseconds."""
    return ns // 1_000_000_000, ns % 1_000_000_000


def diagnostic_status(name: str, level: bytes, message: str, values: dict[str, Any]) -> DiagnosticStatus:
    """One ``DiagnosticStatus`` with ``values`` as key/value strings (floats with 6 significant digits)."""
    def fmt(v: Any) -> str:
        if isinstance(v, float):
            return f"{v:.6g}"
        if isinstance(v, bool):
            return "true" if v else "false"
        return str(v)

    return DiagnosticStatus(level=level, name=name, message=message, hardware_id="piezoarm_sim",
                            values=[KeyValue(key=k, value=fmt(v)) for k, v in values.items()])


def message_class(type_name: str) -> type:
    """The Python class of a message type named ``pkg/msg/Type``."""
    pkg, kind, name = type_name.split("/")
    return getattr(importlib.import_module(f"{pkg}.{kind}"), name)


def check_vector(values: np.ndarray, size: int) -> str | None:
    """None if ``values`` holds ``size`` finite values, else the fault: ``wrong_length``,
    ``nan`` or ``inf``."""
    if values.shape != (size,):
        return "wrong_length"
    if not np.isfinite(values).all():
        return "nan" if np.isnan(values).any() else "inf"
    return None


# --------------------------------------------------------------------------- bookkeeping

class FaultCounter:
    """Counts faults by kind and warns at most once per ``period_s`` (wall) per kind.

    Each warning names the fault, gives a detail of the latest occurrence and the number of
    occurrences since the previous warning of that kind.
    """

    def __init__(self, logger: Any, period_s: float = 1.0) -> None:
        self._logger = logger
        self._period = period_s
        self.counts: dict[str, int] = {}
        self._last_warn: dict[str, float] = {}
        self._since: dict[str, int] = {}

    def report(self, kind: str, detail: str) -> None:
        self.counts[kind] = self.counts.get(kind, 0) + 1
        self._since[kind] = self._since.get(kind, 0) + 1
        now = time.monotonic()
        if now - self._last_warn.get(kind, -math.inf) >= self._period:
            n = self._since[kind]
            self._logger.warning(f"{kind}: {detail}" + (f" ({n} since the last warning)" if n > 1 else ""))
            self._last_warn[kind] = now
            self._since[kind] = 0

    def total(self, *kinds: str) -> int:
        return sum(self.counts.get(k, 0) for k in kinds) if kinds else sum(self.counts.values())


class Histogram:
    """Fixed-bin histogram of durations (µs) with O(1) insertion, for the realtime loop.

    Bins are ``resolution_us`` wide up to ``limit_us``; larger values go to an overflow bin and
    count in :attr:`max_us`. Percentiles are the upper edge of the bin holding them.
    """

    def __init__(self, resolution_us: float = 5.0, limit_us: float = 20000.0) -> None:
        self._res = resolution_us
        self._bins = np.zeros(int(limit_us / resolution_us) + 1, dtype=np.int64)
        self.count = 0
        self.max_us = 0.0
        self.min_us = math.inf

    def add(self, us: float) -> None:
        i = int(us / self._res) if us > 0 else 0
        if i >= self._bins.size:
            i = self._bins.size - 1
        self._bins[i] += 1
        self.count += 1
        if us > self.max_us:
            self.max_us = us
        if us < self.min_us:
            self.min_us = us

    def percentile(self, q: float) -> float:
        """The ``q``-th percentile (0-100) in µs (NaN when empty)."""
        if not self.count:
            return math.nan
        need = math.ceil(q / 100.0 * self.count)
        i = int(np.searchsorted(np.cumsum(self._bins), max(need, 1)))
        return min((i + 1) * self._res, self.max_us) if i < self._bins.size - 1 else self.max_us

    def fraction_at_most(self, us: float) -> float:
        """Fraction of the values ``<= us`` (to the bin resolution)."""
        if not self.count:
            return math.nan
        i = int(us / self._res)
        return float(self._bins[:i].sum()) / self.count


# --------------------------------------------------------------------------- running

HOUSEKEEPING_S = 0.005


class DirectSubscription:
    """A raw subscription of a node that the node takes from itself, outside the executor.

    It is an rcl subscription of the node (it shows in the graph and in ``ros2 node info`` under
    the node, its topic resolved with the node's namespace and remappings) that is not one of
    ``node.subscriptions``, so no executor sees it: the node's spin loop
    (:func:`spin_until_deadline`) waits on it in an rcl wait set (:class:`DirectInputs`) and takes
    the CDR bytes itself. The 7.1.x ``EventsExecutor`` costs 50-90 µs per ``spin_once`` and one
    wake-up per message: a two-process ping-pong ran at about 3,000 exchanges/s through it and
    4,000-4,500 taking directly (``bench/bench_ros.py``).

    ``callback(data)`` (or ``callback(data, info)`` with ``with_info``: rmw's ``MessageInfo``
    dict, ``source_timestamp`` and ``received_timestamp`` in ns) gets each message's bytes.
    """

    def __init__(self, node: Node, msg_type: type, topic: str, qos: QoSProfile,
                 callback: Callable[..., None], *, with_info: bool = False) -> None:
        from rclpy.type_support import check_is_valid_msg_type

        check_is_valid_msg_type(msg_type)  # imports the type support
        with node.handle:
            self.handle = _rclpy.Subscription(node.handle, msg_type, topic, qos.get_c_qos_profile())
        self.msg_type = msg_type
        self.callback = callback
        self.with_info = with_info
        self.topic_name: str = self.handle.get_topic_name()

    def get_publisher_count(self) -> int:
        """Publishers matched with this subscription."""
        with self.handle:
            return self.handle.get_publisher_count()

    def dispatch(self, limit: int = 1_000_000) -> int:
        """Take what has arrived (at most ``limit`` messages) and hand each to the callback."""
        n = 0
        while n < limit:
            with self.handle:
                got = self.handle.take_message(self.msg_type, True)
            if got is None:
                break
            n += 1
            if self.with_info:
                self.callback(got[0], got[1])
            else:
                self.callback(got[0])
        return n

    def destroy(self) -> None:
        self.handle.destroy_when_not_in_use()


class DirectInputs:
    """The :class:`DirectSubscription`-s of a node and the rcl wait set the node blocks on."""

    def __init__(self, context: Context) -> None:
        self._context = context
        self._subs: list[DirectSubscription] = []
        self._wait_set: Any = None

    def __bool__(self) -> bool:
        return bool(self._subs)

    def add(self, sub: DirectSubscription) -> None:
        self._subs.append(sub)
        self._wait_set = None  # sized on the next wait

    def dispatch(self) -> int:
        """Take and handle what has arrived on every input; how many messages that was."""
        return sum(sub.dispatch() for sub in self._subs)

    def wait(self, timeout_s: float) -> None:
        """Block until a message is waiting on any input, or ``timeout_s`` passed."""
        if not self._subs:
            time.sleep(max(timeout_s, 0.0))
            return
        if self._wait_set is None:
            self._wait_set = _rclpy.WaitSet(len(self._subs), 0, 0, 0, 0, 0, self._context.handle)
        ws = self._wait_set
        ws.clear_entities()
        for sub in self._subs:
            ws.add_subscription(sub.handle)
        ws.wait(max(int(timeout_s * 1e9), 0))

    def destroy(self) -> None:
        for sub in self._subs:
            sub.destroy()
        self._subs.clear()
        self._wait_set = None


class PiezoNode(Node):
    """A Node that can ask its ``main()`` to stop with an exit code (:meth:`finish`)."""

    exit_code: int | None = None
    stop_signal: int | None = None
    """Set by :func:`run_node` when SIGINT or SIGTERM asks the node to stop."""
    busy_wait_s: float = 0.0
    """How long before a :meth:`deadline` the spin loop stops sleeping and polls (s)."""
    listened_at: float = -math.inf
    """When the spin loop last started handling what arrived (``time.monotonic()`` s): a node
    behind its deadlines (catching up after a stall of its own) has not read what is waiting."""

    housekeeping_s: float = HOUSEKEEPING_S
    """How often the spin loop lets the executor run (timers, parameter services) while the node
    waits on its direct inputs (s)."""

    def __init__(self, node_name: str, **kwargs: Any) -> None:
        super().__init__(node_name, **kwargs)
        self._published: dict[Any, int] = {}  # messages sent by publish_waiting, per publisher
        self.inputs = DirectInputs(self.context)
        self.housekeeping_due = -math.inf

    def create_direct_subscription(self, msg_type: type, topic: str, callback: Callable[..., None],
                                   qos: QoSProfile, *, with_info: bool = False) -> DirectSubscription:
        """A raw subscription of this node that its spin loop takes from itself (:class:`DirectSubscription`)."""
        sub = DirectSubscription(self, msg_type, topic, qos, callback, with_info=with_info)
        self.inputs.add(sub)
        return sub

    def destroy_node(self) -> None:
        """Destroy the direct subscriptions, then the node."""
        self.inputs.destroy()
        super().destroy_node()

    def deadline(self) -> float | None:
        """When :meth:`on_deadline` is due next (``time.perf_counter()`` s), or None."""
        return None

    def on_deadline(self) -> None:
        """Called by the spin loop as soon as :meth:`deadline` has passed."""

    def spin_pass(self, executor: Any) -> None:
        """One pass of the node's spin loop (default: :func:`spin_until_deadline`)."""
        spin_until_deadline(self, executor)

    def finish(self, code: int, message: str | None = None) -> None:
        """Stop spinning and exit with ``code``; ``message`` is logged (error if ``code`` != 0)."""
        if self.exit_code is not None:
            return
        if message:
            (self.get_logger().info if code == 0 else self.get_logger().error)(message)
        self.exit_code = code

    def published_counts(self) -> dict[str, int]:
        """Messages published so far through :meth:`publish_waiting`, per topic (full name).

        ``/diagnostics`` reports them (``published <topic>``), so that a bag's counts can be
        checked against what was sent: the difference is what the recorder lost.
        """
        return {pub.topic_name: n for pub, n in self._published.items()}

    def publish_waiting(self, pub: Any, msg: Any, give_up_s: float = PUBLISH_GIVE_UP_S) -> bool:
        """Publish, waiting while a KEEP_ALL history is full.

        A reliable reader that stops acknowledging (a recorder killed with SIGKILL, until its
        participant's lease expires) fills a KEEP_ALL writer's history; rmw then fails the
        publish after blocking briefly. This retries (warning once a second) until the message
        goes out, the node is asked to stop or ``give_up_s`` passes; False then (the node
        :meth:`finish`-es with exit code 1).
        """
        start = time.monotonic()
        while True:
            try:
                pub.publish(msg)
                self._published[pub] = self._published.get(pub, 0) + 1
                return True
            except RCLError as exc:
                waited = time.monotonic() - start
                if self.stop_signal is not None or waited > give_up_s:
                    self.finish(1, f"{pub.topic_name}: cannot publish for {waited:.1f} s ({exc}); giving up")
                    return False
                self.get_logger().warning(f"{pub.topic_name}: publishing blocked ({exc}): a reliable subscriber "
                                          f"stopped acknowledging (a killed recorder?); retrying",
                                          throttle_duration_sec=1.0)

    def on_stop_requested(self, executor: Any) -> None:
        """Called once when SIGINT or SIGTERM asks the node to stop; the recorder drains here."""

    def close(self) -> None:
        """Called once before ``destroy_node()``: waits (at most :data:`ACK_TIMEOUT_S` per
        publisher) until every reliable subscriber has acknowledged what was published, so a
        lagging recorder still gets the end of the run. Nodes holding files extend this."""
        from concurrent.futures import ThreadPoolExecutor

        pubs = [pub for pub in self.publishers if pub.get_subscription_count() > 0]
        if not pubs:
            return
        # acknowledgements come with the writers' periodic heartbeats: wait for all at once
        with ThreadPoolExecutor(len(pubs)) as pool:
            acked = list(pool.map(lambda pub: pub.wait_for_all_acked(Duration(seconds=ACK_TIMEOUT_S)), pubs))
        for pub, ok in zip(pubs, acked):
            if not ok:
                self.get_logger().warning(f"{pub.topic_name}: not every subscriber acknowledged the last messages")


class _StopRequest:
    """SIGINT/SIGTERM set :attr:`signum` (Python-level handlers: the executor returns at least
    every :data:`SPIN_PERIOD_S`, so the request is seen within that)."""

    def __init__(self) -> None:
        self.signum: int | None = None
        self.node: PiezoNode | None = None

    def __call__(self, signum: int, frame: Any) -> None:
        self.signum = signum
        if self.node is not None:
            self.node.stop_signal = signum


SPIN_PERIOD_S = 0.1
ACK_TIMEOUT_S = 5.0


def make_executor(context: Context) -> Any:
    """``rclpy.experimental.EventsExecutor`` for ``context`` (drive it with ``spin_once``)."""
    from rclpy.experimental import EventsExecutor

    return EventsExecutor(context=context)


def spin_until_deadline(node: PiezoNode, executor: Any) -> None:
    """One pass of the spin loop: handle what arrives, and call the node's deadline on time.

    The node's per-step inputs are :class:`DirectSubscription`-s: the loop takes what has arrived
    on them, and otherwise waits on them in an rcl wait set (no executor wake-up in between: a
    blocked ``EventsExecutor.spin_once`` costs 50-90 µs a call in the 7.1.x wheels, a wait set
    wake-up a few µs). Every ``node.housekeeping_s`` the executor runs once without waiting
    (timers, parameter services, the callbacks of any other node it holds). A node without
    direct inputs sleeps in the executor instead.

    With a deadline (the realtime tick) the loop waits until ``busy_wait_s`` before it, then
    polls the inputs and the clock actively, so the deadline is met within a few µs instead of
    the wake-up latency of a sleep.
    """
    now = time.perf_counter()
    if now >= node.housekeeping_due:
        node.housekeeping_due = now + node.housekeeping_s
        executor.spin_once(timeout_sec=0.0)
        now = time.perf_counter()
    if node.inputs.dispatch():
        return
    due = node.deadline()
    limit = max(node.housekeeping_due - now, 0.0)
    if due is not None:
        remaining = due - now
        if remaining <= node.busy_wait_s:
            while time.perf_counter() < due:
                node.inputs.dispatch()
            node.on_deadline()
            return
        limit = min(limit, remaining - node.busy_wait_s)
    node.listened_at = time.monotonic()
    if node.inputs:
        node.inputs.wait(limit)
        node.inputs.dispatch()
    else:
        executor.spin_once(timeout_sec=min(limit, SPIN_PERIOD_S) if due is not None else SPIN_PERIOD_S)


_LIBC: Any = None


def release_free_memory() -> bool:
    """Linux/glibc: hand the heap's free pages back to the operating system (``malloc_trim(0)``,
    1-4 ms here); False where there is no glibc.

    A process that allocates and frees a buffer per message (the recorder) otherwise keeps
    growing its resident set by freed-but-kept pages: +0.8 MB/min in a 10-min realtime run, with
    the Python heap itself flat (tracemalloc). Long-running Python services do the same (e.g.
    Dask's workers trim periodically)."""
    global _LIBC
    if not sys.platform.startswith("linux"):
        return False
    try:
        if _LIBC is None:
            import ctypes

            _LIBC = ctypes.CDLL("libc.so.6")
        _LIBC.malloc_trim(0)
    except (OSError, AttributeError):
        return False
    return True


def set_timer_slack(seconds: float) -> None:
    """Linux: shorten the calling thread's timer slack (default 50 µs) so sleeps end on time."""
    if sys.platform.startswith("linux"):
        try:
            import ctypes

            ctypes.CDLL("libc.so.6", use_errno=True).prctl(29, max(1, int(seconds * 1e9)))  # PR_SET_TIMERSLACK
        except OSError:
            pass


_RCL_LOCATION = re.compile(r",? at /\S+:\d+")


def ros_arguments_error(exc: BaseException) -> ConfigError:
    """rcl's refusal of the command line (``--ros-args``: a remap rule, ``-p``, ``--params-file``,
    ``--log-level``) as one :class:`ConfigError` line, without rcl's source locations."""
    text = " ".join(_RCL_LOCATION.sub("", str(exc)).split())
    return ConfigError(f"bad ROS arguments: {text.removeprefix('failed to initialize rcl: ')}")


def run_node(name: str, factory: Callable[[Context], PiezoNode], args: list[str] | None = None) -> int:
    """The ``main()`` of a node: init, build, spin, stop on SIGINT/SIGTERM, clean up.

    A :class:`~piezoarm_ros.errors.PiezoarmError` while building the node (a bad parameter or
    configuration, a failed design) is logged as one FATAL line and gives its exit code (2 for
    a bad configuration); the node's :meth:`PiezoNode.finish` code otherwise; 0 after a
    requested stop.
    """
    context = Context()
    # rcl logs its own error lines about a bad command line before raising: keep them quiet so
    # that the user gets the one FATAL line below
    rclpy.logging.set_logger_level("rcl", rclpy.logging.LoggingSeverity.FATAL)
    try:
        rclpy.init(args=args if args is not None else sys.argv, context=context,
                   signal_handler_options=SignalHandlerOptions.NO)
    except RCLError as exc:  # a malformed --ros-args, a missing or unreadable --params-file
        rclpy.logging.get_logger(name).fatal(str(ros_arguments_error(exc)))
        return ConfigError.exit_code
    finally:
        rclpy.logging.set_logger_level("rcl", rclpy.logging.LoggingSeverity.UNSET)
    stop = _StopRequest()
    previous = {s: signal.signal(s, stop) for s in (signal.SIGINT, signal.SIGTERM)}
    node: PiezoNode | None = None
    code = 0
    try:
        node = factory(context)
        stop.node = node
        executor = make_executor(context)
        executor.add_node(node)
        while node.exit_code is None and stop.signum is None and context.ok():
            node.spin_pass(executor)
        if stop.signum is not None and node.exit_code is None:
            node.get_logger().info(f"stopping on {signal.Signals(stop.signum).name}")
            node.on_stop_requested(executor)
        code = node.exit_code or 0
    except PiezoarmError as exc:
        rclpy.logging.get_logger(name).fatal(str(exc))
        code = exc.exit_code
    except (KeyboardInterrupt, ExternalShutdownException):
        code = 0
    finally:
        if node is not None:
            try:
                node.close()
            except PiezoarmError as exc:
                rclpy.logging.get_logger(name).fatal(str(exc))
                code = code or exc.exit_code
            node.destroy_node()
        rclpy.try_shutdown(context=context)
        for s, handler in previous.items():
            signal.signal(s, handler)
    return code
