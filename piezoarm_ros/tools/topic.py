"""``piezoarm topic list | info | echo | hz``: the everyday ``ros2 topic`` verbs on rclpy's graph API.

``ros2cli`` is not installable from PyPI; these verbs behave as its daemon-less forms do. With no
daemon keeping the graph, each call discovers it afresh: ``list`` and ``info`` listen for
``--spin-time`` (default 3.5 s: Fast DDS re-announces every participant every 3 s, and a fresh
participant often misses the first announcements of a busy one), then until the graph has been
quiet for 0.5 s.

- ``list [-t]``: every topic of the graph, with ``-t`` its type(s) in brackets.
- ``info TOPIC [-v]``: its type, the number of publishers and subscriptions; ``-v`` adds one
  block per endpoint (node, type, type hash, GID, QoS).
- ``echo TOPIC [--once] [--field a.b]``: each message as YAML (the form of
  ``rosidl_runtime_py.message_to_yaml``: fields in declaration order, arrays as block
  sequences, floats with every digit), followed by ``---``; ``--field`` prints one field,
  dotted for nested ones (``layout.dim``).
- ``hz TOPIC [--window N]``: every second the average rate and the min, max and standard
  deviation of the period over the last ``N`` messages (receive times, monotonic clock).

``echo`` and ``hz`` run until Ctrl-C (exit code 0), ``--once`` or ``--reports N``.

The subscriptions of ``echo`` and ``hz`` take the publishers' reliability (best effort if any
publisher is) and durability (transient local only if every one is). The tool's node is hidden
(its name starts with ``_``) and has no parameter services. A topic that does not appear within
``--spin-time`` is an error (exit code 1).
"""
from __future__ import annotations

import argparse
import array
import math
import signal
import statistics
import sys
import threading
import time
from collections import deque
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import IO, Any

import yaml

from ..errors import ConfigError, PiezoarmError
from .replay import message_class

POLL_S = 0.05
ANNOUNCE_PERIOD_S = 3.5
"""Fast DDS announces every participant every 3 s: a tool that missed the first announcements
sees the graph after at most that long."""
WAIT_S = 5.0
"""Default longest wait for a topic or a publisher to appear (more than one announcement period)."""
SETTLE_S = 0.5
"""The graph counts as discovered once it has not changed for this long."""
SPIN_S = ANNOUNCE_PERIOD_S
"""Default discovery time of ``list`` and ``info``: one announcement period, so that every running
participant has been heard from (a shorter wait often shows a graph with a node missing)."""


# --------------------------------------------------------------------------- messages as YAML

def message_to_dict(msg: Any) -> Any:
    """A message as plain Python data: a dict per message (fields in declaration order), lists
    for sequences and arrays, Python floats and ints; other values as they are."""
    if hasattr(msg, "get_fields_and_field_types"):
        return {name: message_to_dict(getattr(msg, name)) for name in msg.get_fields_and_field_types()}
    if isinstance(msg, (list, tuple, array.array)):
        return [message_to_dict(v) for v in msg]
    if hasattr(msg, "tolist"):  # numpy arrays and scalars
        return msg.tolist()
    if isinstance(msg, bytes):
        return list(msg)
    return msg


class _Dumper(yaml.SafeDumper):
    """Block YAML like ``rosidl_runtime_py.message_to_yaml``: sequences indented under their key,
    no aliases."""

    def increase_indent(self, flow: bool = False, indentless: bool = False) -> None:
        super().increase_indent(flow, False)

    def ignore_aliases(self, data: Any) -> bool:
        return True


def _float(dumper: yaml.SafeDumper, value: float) -> Any:
    """Floats with ``repr`` precision (every digit; ``.nan``, ``.inf`` as YAML spells them)."""
    if math.isnan(value):
        text = ".nan"
    elif math.isinf(value):
        text = ".inf" if value > 0 else "-.inf"
    else:
        text = repr(value)
    return dumper.represent_scalar("tag:yaml.org,2002:float", text)


_Dumper.add_representer(float, _float)


def to_yaml(value: Any) -> str:
    """YAML text of a message or of plain data (``message_to_dict`` first)."""
    data = message_to_dict(value)
    if not isinstance(data, (dict, list)):
        return yaml.dump(data, Dumper=_Dumper, default_flow_style=False, width=sys.maxsize).removesuffix("...\n")
    return yaml.dump(data, Dumper=_Dumper, default_flow_style=False, sort_keys=False, width=sys.maxsize,
                     allow_unicode=True)


def get_field(msg: Any, path: str) -> Any:
    """The value at a dotted field path (``layout.dim``); list items by index (``dim.1.label``).

    Raises
    ------
    ConfigError
        If a part of the path does not exist, naming the fields there are.
    """
    value = msg
    for part in path.split("."):
        if hasattr(value, "get_fields_and_field_types"):
            fields = list(value.get_fields_and_field_types())
            if part not in fields:
                raise ConfigError(f"--field {path}: no field {part!r} (there are: {', '.join(fields)})")
            value = getattr(value, part)
        elif isinstance(value, (list, tuple, array.array)) or hasattr(value, "tolist"):
            try:
                value = value[int(part)]
            except (ValueError, IndexError):
                raise ConfigError(f"--field {path}: {part!r} is not an index of a sequence of "
                                  f"{len(value)}") from None
        else:
            raise ConfigError(f"--field {path}: {part!r} is below a value that has no fields")
    return value


def check_field(cls: type, path: str) -> None:
    """Check a dotted field path against a message class before any message arrives: field
    names must exist, an index must follow a sequence (the index itself is checked on each
    message)."""
    kind, value = "msg", cls()
    for part in path.split("."):
        if kind == "seq":
            if not part.isdigit():
                raise ConfigError(f"--field {path}: {part!r} follows a sequence (give an index: 0, 1, ...)")
            kind, value = ("msg", value) if value is not None else ("value", None)
            continue
        if kind != "msg":
            raise ConfigError(f"--field {path}: {part!r} is below a value that has no fields")
        fields = value.get_fields_and_field_types()
        if part not in fields:
            raise ConfigError(f"--field {path}: no field {part!r} (there are: {', '.join(fields)})")
        spec = fields[part]
        if spec.startswith("sequence<") or spec.endswith("]"):
            inner = spec.removeprefix("sequence<").split(">")[0].split("[")[0].split(",")[0]
            kind, value = "seq", _element(inner)
        elif "/" in spec:
            kind, value = "msg", getattr(value, part)
        else:
            kind, value = "value", None


def _element(type_text: str) -> Any:
    """A default instance of a sequence's element type (``std_msgs/MultiArrayDimension``), or
    None for a primitive type."""
    if "/" not in type_text:
        return None
    try:
        return message_class(type_text)()
    except PiezoarmError:
        return None


# --------------------------------------------------------------------------- the tool's node

@contextmanager
def tool_node(name: str = "topic") -> Iterator[Any]:
    """A hidden node in its own context; SIGINT/SIGTERM raise KeyboardInterrupt meanwhile."""
    import os

    import rclpy
    from rclpy.context import Context
    from rclpy.node import Node
    from rclpy.signals import SignalHandlerOptions

    context = Context()
    rclpy.init(args=[], context=context, signal_handler_options=SignalHandlerOptions.NO)
    previous: dict[int, Any] = {}
    if threading.current_thread() is threading.main_thread():
        def interrupt(signum: int, frame: Any) -> None:
            raise KeyboardInterrupt

        previous = {s: signal.signal(s, interrupt) for s in (signal.SIGINT, signal.SIGTERM)}
    node = None
    try:
        node = Node(f"_piezoarm_{name}_{os.getpid()}", context=context, start_parameter_services=False,
                    enable_rosout=False)
        yield node
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown(context=context)
        for s, handler in previous.items():
            signal.signal(s, handler)


def _topic_types(node: Any) -> dict[str, list[str]]:
    return dict(node.get_topic_names_and_types())


def wait_for_topic(node: Any, topic: str, spin_time_s: float) -> list[str]:
    """Wait up to ``spin_time_s`` for ``topic`` to appear in the graph; its types.

    Raises
    ------
    PiezoarmError
        If it does not appear in time.
    """
    deadline = time.monotonic() + spin_time_s
    while True:
        types = _topic_types(node).get(topic)
        if types:
            return list(types)
        if time.monotonic() >= deadline:
            raise PiezoarmError(f"topic {topic} does not appear to be published (waited {spin_time_s:g} s; "
                                "is the node running, on this ROS_DOMAIN_ID?)")
        time.sleep(POLL_S)


def wait_for_publishers(node: Any, topic: str, spin_time_s: float) -> tuple[type, list[Any]]:
    """Wait for a publisher of ``topic``; its message class and the publishers' endpoint infos."""
    deadline = time.monotonic() + spin_time_s
    while True:
        infos = node.get_publishers_info_by_topic(topic)
        if infos:
            break
        if time.monotonic() >= deadline:
            raise PiezoarmError(f"topic {topic} has no publisher (waited {spin_time_s:g} s; "
                                "is the node running, on this ROS_DOMAIN_ID?)")
        time.sleep(POLL_S)
    types = sorted({i.topic_type for i in infos})
    if len(types) != 1:
        raise PiezoarmError(f"topic {topic} is published with several types ({', '.join(types)})")
    try:
        cls = message_class(types[0])
    except PiezoarmError as exc:
        raise PiezoarmError(f"topic {topic}: {exc}") from None
    return cls, infos


def subscription_qos(infos: list[Any], depth: int) -> Any:
    """A subscription QoS every publisher in ``infos`` is compatible with (``ros2 topic``'s choice)."""
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    best_effort = any(i.qos_profile.reliability == ReliabilityPolicy.BEST_EFFORT for i in infos)
    transient = bool(infos) and all(i.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL for i in infos)
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth,
                      reliability=ReliabilityPolicy.BEST_EFFORT if best_effort else ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL if transient else DurabilityPolicy.VOLATILE)


def _resolve(node: Any, topic: str) -> str:
    try:
        return node.resolve_topic_name(topic)
    except Exception as exc:  # rclpy raises a bare RCLError/ValueError for an invalid name
        raise ConfigError(f"topic name {topic!r} is not valid ({' '.join(str(exc).split())})") from None


# --------------------------------------------------------------------------- verbs

def _other_nodes(node: Any) -> list[str]:
    return [n for n in node.get_node_names() if n != node.get_name()]


UNKNOWN_NODE = "_NODE_NAME_UNKNOWN_"
"""What rmw names the node of an endpoint whose participant's node list has not arrived yet."""


def settle(read: Callable[[], Any], min_s: float, max_s: float, ok: Callable[[Any], bool] = lambda v: True,
           quiet_s: float = SETTLE_S) -> Any:
    """Poll ``read()`` until, after at least ``min_s``, its value has not changed for ``quiet_s``
    and ``ok(value)`` holds; at ``max_s`` return the latest value anyway.

    Discovery is incremental (participants, then their endpoints, then their node names): a
    graph read once after a fixed wait can show half of it.
    """
    start = time.monotonic()
    value = read()
    since = start
    while True:
        time.sleep(POLL_S)
        now = time.monotonic()
        new = read()
        if new != value:
            value, since = new, now
        if now - start >= max_s or (now - start >= min_s and now - since >= quiet_s and ok(value)):
            return value


def topic_list(spin_time_s: float = SPIN_S, show_types: bool = False, out: IO[str] = sys.stdout) -> dict[str, list[str]]:
    """Print the topics of the graph; return them with their types.

    Discovery goes on for at least ``spin_time_s``, then until the graph has been quiet for
    :data:`SETTLE_S`; while it shows no other node, up to :data:`ANNOUNCE_PERIOD_S` (a
    participant that missed the first announcements of the others learns of them at their next
    periodic announcement, every 3 s in Fast DDS).
    """
    with tool_node("topic_list") as node:
        def read() -> tuple[Any, ...]:
            return tuple(sorted((t, tuple(ty)) for t, ty in _topic_types(node).items())), bool(_other_nodes(node))

        settle(read, spin_time_s, max(spin_time_s, ANNOUNCE_PERIOD_S), ok=lambda v: v[1])
        topics = _topic_types(node)
    for name in sorted(topics):
        print(f"{name} [{', '.join(topics[name])}]" if show_types else name, file=out)
    return topics


def _duration_text(d: Any) -> str:
    ns = d.nanoseconds
    if ns <= 0 or ns >= 9223372036854775807 or d.nanoseconds // 1_000_000_000 >= 2147483647:
        return "Infinite"
    return f"{ns} nanoseconds"


def _endpoint_block(info: Any) -> list[str]:
    qos = info.qos_profile
    history = qos.history.name if qos.history.name == "UNKNOWN" else f"{qos.history.name} ({qos.depth})"
    gid = ".".join(f"{b:02x}" for b in info.endpoint_gid)
    type_hash = str(info.topic_type_hash) if getattr(info, "topic_type_hash", None) is not None else "UNKNOWN"
    return [
        f"Node name: {info.node_name}",
        f"Node namespace: {info.node_namespace}",
        f"Topic type: {info.topic_type}",
        f"Topic type hash: {type_hash}",
        f"Endpoint type: {info.endpoint_type.name}",
        f"GID: {gid}",
        "QoS profile:",
        f"  Reliability: {qos.reliability.name}",
        f"  History (Depth): {history}",
        f"  Durability: {qos.durability.name}",
        f"  Lifespan: {_duration_text(qos.lifespan)}",
        f"  Deadline: {_duration_text(qos.deadline)}",
        f"  Liveliness: {qos.liveliness.name}",
        f"  Liveliness lease duration: {_duration_text(qos.liveliness_lease_duration)}",
        "",
    ]


def topic_info(topic: str, spin_time_s: float = SPIN_S, verbose: bool = False, timeout_s: float = WAIT_S,
               out: IO[str] = sys.stdout) -> dict[str, Any]:
    """Print a topic's type(s) and its publisher and subscription counts (``-v``: each endpoint
    and its QoS); return them as ``{types, publishers, subscriptions}`` (lists of endpoint infos).

    Discovery goes on for ``spin_time_s``, and up to ``timeout_s`` until the topic appears.
    """
    with tool_node("topic_info") as node:
        name = _resolve(node, topic)
        start = time.monotonic()
        wait_for_topic(node, name, max(timeout_s, spin_time_s))

        def read() -> tuple[Any, ...]:
            endpoints = [(i.node_namespace, i.node_name, i.endpoint_type.name, bytes(i.endpoint_gid))
                         for i in (*node.get_publishers_info_by_topic(name),
                                   *node.get_subscriptions_info_by_topic(name))]
            return tuple(_topic_types(node).get(name, ())), tuple(sorted(endpoints))

        left = max(0.0, spin_time_s - (time.monotonic() - start))
        settle(read, left, max(left, timeout_s), ok=lambda v: all(e[1] != UNKNOWN_NODE for e in v[1]))
        types = list(_topic_types(node).get(name, ()))
        pubs = node.get_publishers_info_by_topic(name)
        subs = node.get_subscriptions_info_by_topic(name)
    lines = [f"Type: {'; '.join(types)}"]
    if verbose:
        lines += ["", f"Publisher count: {len(pubs)}", ""]
        for info in pubs:
            lines += _endpoint_block(info)
        lines += [f"Subscription count: {len(subs)}", ""]
        for info in subs:
            lines += _endpoint_block(info)
    else:
        lines += [f"Publisher count: {len(pubs)}", f"Subscription count: {len(subs)}"]
    print("\n".join(lines).rstrip("\n"), file=out)
    return {"types": types, "publishers": pubs, "subscriptions": subs}


def _spin(node: Any, until: Callable[[], bool], timeout_s: float | None) -> bool:
    """Spin ``node`` until ``until()`` is true (True) or ``timeout_s`` passed (False)."""
    from rclpy.executors import SingleThreadedExecutor

    executor = SingleThreadedExecutor(context=node.context)
    executor.add_node(node)
    deadline = None if not timeout_s else time.monotonic() + timeout_s
    try:
        while not until():
            if deadline is not None and time.monotonic() >= deadline:
                return False
            executor.spin_once(timeout_sec=POLL_S if deadline is None else max(0.0, min(POLL_S, deadline - time.monotonic())))
        return True
    finally:
        executor.remove_node(node)
        executor.shutdown(timeout_sec=1.0)


def topic_echo(topic: str, *, once: bool = False, field: str | None = None, spin_time_s: float = WAIT_S,
               timeout_s: float | None = None, count: int | None = None, qos_depth: int = 10,
               out: IO[str] = sys.stdout) -> list[Any]:
    """Print the messages of a topic as YAML, each followed by ``---``.

    Parameters
    ----------
    once, count
        Stop after the first message, or after ``count`` messages (default: until Ctrl-C).
    field
        Print only this (dotted) field.
    spin_time_s
        How long to wait for a publisher of the topic to appear.
    timeout_s
        Give up (error) when no message arrived within this time (None: wait forever).

    Returns
    -------
    list
        The messages printed (all of them; with neither ``once`` nor ``count`` nothing is kept).
    """
    limit = 1 if once else count
    printed: list[Any] = []
    seen = [0]
    with tool_node("topic_echo") as node:
        name = _resolve(node, topic)
        cls, infos = wait_for_publishers(node, name, spin_time_s)
        if field is not None:
            check_field(cls, field)  # a bad field name fails now, not at the first message

        def on_message(msg: Any) -> None:
            if limit is not None and seen[0] >= limit:
                return
            seen[0] += 1
            value = msg if field is None else get_field(msg, field)
            print(to_yaml(value) + "---", file=out, flush=True)
            if limit is not None:
                printed.append(msg)

        node.create_subscription(cls, name, on_message, subscription_qos(infos, qos_depth))
        done = _spin(node, lambda: limit is not None and seen[0] >= limit, timeout_s)
    if not done:
        raise PiezoarmError(f"topic {name}: no message within {timeout_s:g} s")
    return printed


class RateWindow:
    """Receive times of the last ``window`` messages and their period statistics."""

    def __init__(self, window: int) -> None:
        self.times: deque[float] = deque(maxlen=window + 1)
        self.received = 0

    def add(self, t: float) -> None:
        self.times.append(t)
        self.received += 1

    def stats(self) -> dict[str, float] | None:
        """``rate`` (Hz), ``min``/``max``/``std`` of the period (s) and ``window`` (periods);
        None before two messages."""
        if len(self.times) < 2:
            return None
        t = list(self.times)
        periods = [b - a for a, b in zip(t, t[1:])]
        mean = (t[-1] - t[0]) / len(periods)
        return {"rate": 1.0 / mean if mean > 0 else math.inf, "min": min(periods), "max": max(periods),
                "std": statistics.pstdev(periods), "window": len(periods)}


def topic_hz(topic: str, *, window: int = 10000, spin_time_s: float = WAIT_S, reports: int | None = None,
             period_s: float = 1.0, timeout_s: float | None = None, out: IO[str] = sys.stdout) -> list[dict[str, float]]:
    """Print the rate of a topic every ``period_s`` (as ``ros2 topic hz``); return the reports.

    The subscription takes raw (serialized) messages: nothing is decoded, so the measurement
    costs little. ``reports`` ends it after that many reports (default: until Ctrl-C);
    ``timeout_s`` is an error when no message came within that time.
    """
    rates = RateWindow(window)
    results: list[dict[str, float]] = []
    with tool_node("topic_hz") as node:
        name = _resolve(node, topic)
        cls, infos = wait_for_publishers(node, name, spin_time_s)
        node.create_subscription(cls, name, lambda _data: rates.add(time.monotonic()),
                                 subscription_qos(infos, max(window, 100)), raw=True)
        started = time.monotonic()
        next_report = [started + period_s]

        def report_due() -> bool:
            now = time.monotonic()
            if now < next_report[0]:
                return False
            next_report[0] += period_s
            stats = rates.stats()
            if stats is None:
                if timeout_s and now - started > timeout_s:
                    raise PiezoarmError(f"topic {name}: no message within {timeout_s:g} s")
                return False
            results.append(stats)
            print(f"average rate: {stats['rate']:.3f}\n\tmin: {stats['min']:.6f}s max: {stats['max']:.6f}s "
                  f"std dev: {stats['std']:.6f}s window: {stats['window']}", file=out, flush=True)
            return reports is not None and len(results) >= reports

        _spin(node, report_due, None)
    return results


# --------------------------------------------------------------------------- CLI

def _positive(kind: type) -> Callable[[str], Any]:
    def parse(text: str) -> Any:
        try:
            value = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
        if not value > 0:
            raise argparse.ArgumentTypeError(f"{text!r} is not allowed (allowed: > 0)")
        return value

    return parse


def _cmd_list(a: argparse.Namespace) -> int:
    topic_list(a.spin_time, a.show_types)
    return 0


def _cmd_info(a: argparse.Namespace) -> int:
    topic_info(a.topic, a.spin_time, a.verbose, timeout_s=a.timeout)
    return 0


def _cmd_echo(a: argparse.Namespace) -> int:
    try:
        topic_echo(a.topic, once=a.once, field=a.field, spin_time_s=a.spin_time, timeout_s=a.timeout,
                   qos_depth=a.qos_depth)
    except KeyboardInterrupt:  # Ctrl-C is how an endless echo ends
        pass
    return 0


def _cmd_hz(a: argparse.Namespace) -> int:
    try:
        topic_hz(a.topic, window=a.window, spin_time_s=a.spin_time, reports=a.reports, timeout_s=a.timeout)
    except KeyboardInterrupt:  # Ctrl-C is how an endless hz ends
        pass
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    """Add ``piezoarm topic`` and its verbs."""
    p = sub.add_parser("topic", help="list, inspect, echo and time topics (like ros2 topic)",
                       description=__doc__.split("\n\n")[0].replace("``", ""))
    verbs = p.add_subparsers(dest="verb", metavar="VERB", required=True)
    wait = f"how long to wait for a publisher to appear (default {WAIT_S:g} s)"

    v = verbs.add_parser("list", help="the topics of the ROS graph")
    v.add_argument("-t", "--show-types", action="store_true", help="also print each topic's type")
    v.add_argument("--spin-time", type=float, default=SPIN_S, metavar="S",
                   help=f"discovery time (default {SPIN_S:g} s, one DDS announcement period)")
    v.set_defaults(func=_cmd_list)

    v = verbs.add_parser("info", help="type, publisher and subscription counts of a topic")
    v.add_argument("topic")
    v.add_argument("-v", "--verbose", action="store_true", help="every endpoint with its node and QoS")
    v.add_argument("--spin-time", type=float, default=SPIN_S, metavar="S",
                   help=f"discovery time (default {SPIN_S:g} s, one DDS announcement period)")
    v.add_argument("--timeout", type=_positive(float), default=WAIT_S, metavar="S",
                   help=f"how long to wait for the topic to appear (default {WAIT_S:g} s)")
    v.set_defaults(func=_cmd_info)

    v = verbs.add_parser("echo", help="print the messages of a topic as YAML")
    v.add_argument("topic")
    v.add_argument("--once", action="store_true", help="print one message and exit")
    v.add_argument("--field", metavar="A.B", help="print only this field (dotted; indices for sequences: "
                                                  "layout.dim.0.label)")
    v.add_argument("--spin-time", type=_positive(float), default=WAIT_S, metavar="S", help=wait)
    v.add_argument("--timeout", type=_positive(float), metavar="S",
                   help="give up when no message came within S (default: wait)")
    v.add_argument("--qos-depth", type=_positive(int), default=10, metavar="N", help="queue depth (default 10)")
    v.set_defaults(func=_cmd_echo)

    v = verbs.add_parser("hz", help="the rate of a topic, with min/max/std of the period")
    v.add_argument("topic")
    v.add_argument("-w", "--window", type=_positive(int), default=10000, metavar="N",
                   help="messages the statistics are over (default 10000)")
    v.add_argument("--spin-time", type=_positive(float), default=WAIT_S, metavar="S", help=wait)
    v.add_argument("--reports", type=_positive(int), metavar="N", help="exit after N reports (default: Ctrl-C)")
    v.add_argument("--timeout", type=_positive(float), metavar="S",
                   help="give up when no message came within S (default: wait)")
    v.set_defaults(func=_cmd_hz)
