"""The one place that touches rclpy's private C extension, behind a version guard.

``rclpy.impl.implementation_singleton`` is not rclpy's public API and may change in any release.
Three things use it, each only through this module and each with a public fallback:

- rcl subscriptions that no executor sees and an rcl wait set over them (:func:`subscription`,
  :class:`HandleWait`): the nodes' ``private`` input path (:mod:`piezoarm_ros.ros.inputs`,
  :mod:`piezoarm_ros.ros.compose`); the ``public`` path (``raw=True`` subscriptions on the
  executor) serves any other rclpy;
- a log line handed to rcutils without rclpy's caller lookup (:func:`log_direct`); falls back
  to the logger's own call;
- rcl's exception class (:data:`RCLError`).

:data:`PRIVATE_AVAILABLE` is true only on the rclpy versions in :data:`CHECKED_RCLPY`, on which
the test suite runs both paths.
"""
from __future__ import annotations

import importlib.metadata
from typing import Any

CHECKED_RCLPY = ("7.1.",)
"""rclpy versions (prefixes) whose private ``_rclpy.Subscription``/``_rclpy.WaitSet`` the private
path was written and tested against (the Jazzy wheels, 7.1.x)."""

try:
    from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
except ImportError:  # pragma: no cover -- another rclpy layout
    _rclpy = None

RCLError: type[Exception] = _rclpy.RCLError if _rclpy is not None else RuntimeError
"""What rcl calls raise (a publish refused by a full KEEP_ALL history, a bad command line)."""
RCLPY_VERSION = importlib.metadata.version("rclpy")
PRIVATE_AVAILABLE = (_rclpy is not None and hasattr(_rclpy, "Subscription") and hasattr(_rclpy, "WaitSet")
                     and RCLPY_VERSION.startswith(CHECKED_RCLPY))


def subscription(node: Any, msg_type: type, topic: str, qos: Any) -> Any:
    """An rcl subscription of ``node`` that is not in ``node.subscriptions`` (no executor takes
    from it); only where :data:`PRIVATE_AVAILABLE`."""
    from rclpy.type_support import check_is_valid_msg_type

    check_is_valid_msg_type(msg_type)  # imports the type support
    with node.handle:
        return _rclpy.Subscription(node.handle, msg_type, topic, qos.get_c_qos_profile())


class HandleWait:
    """An rcl wait set over subscription handles, rebuilt only when the handles change."""

    def __init__(self, context: Any) -> None:
        self.context = context
        self._handles: list[Any] = []
        self._wait_set: Any = None

    def wait(self, handles: list[Any], timeout_s: float) -> None:
        """Block until a message waits on any of ``handles``, or ``timeout_s`` passed."""
        if self._wait_set is None or handles != self._handles:
            self._handles = list(handles)
            self._wait_set = _rclpy.WaitSet(len(handles), 0, 0, 0, 0, 0, self.context.handle)
        ws = self._wait_set
        ws.clear_entities()
        for handle in handles:
            ws.add_subscription(handle)
        ws.wait(max(int(timeout_s * 1e9), 0))


def log_direct(severity: Any, name: str, message: str, function: str, file: str) -> bool:
    """Hand ``message`` to rcutils for logger ``name`` as ``RcutilsLogger.log`` does at its end
    (same console line, same ``/rosout``), without its caller lookup; False where that C entry
    point is not there (the caller then logs the ordinary way)."""
    if _rclpy is None:
        return False
    try:
        _rclpy.rclpy_logging_rcutils_log(severity, name, message, function, file, 0)
    except (AttributeError, TypeError):  # another rclpy
        return False
    return True
