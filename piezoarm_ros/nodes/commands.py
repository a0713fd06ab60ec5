"""The plant's command gate: which received voltage command ``u_k`` it may apply, and the counts.

No ROS: the plant hands in the decoded step tag and values (:func:`~piezoarm_ros.ros.wire.decode_checked`
has rejected malformed ones). A command is

- rejected as ``unsolicited`` while no step runs, or (realtime) tagged with a step not published
  (negative or ahead of the last one);
- rejected as ``malformed_tag`` (a layout or ``step=`` label that :func:`~piezoarm_ros.protocol.step_of`
  refuses) or ``untagged`` in lockstep always, in realtime unless the sender rule allows it
  (``untagged_ok``, :mod:`piezoarm_ros.ros.senders`): then it is held as an untagged command;
- clamped to ``±voltage_limit_v`` (counted) when any ``|u_i|`` exceeds it;
- (lockstep) rejected as ``stale`` unless it answers the one step the plant waits for: so no step
  is lost, doubled or answered twice;
- otherwise accepted; (realtime) one tagged with a step older than the last published is late.
"""
from __future__ import annotations

import numpy as np

from ..protocol import MALFORMED
from ..ros.diagnostics import FaultCounter

REJECTED_KINDS = ("wrong_length", "nan", "inf", "stale", "unsolicited", "undecodable", "oversized",
                  "malformed_tag", "untagged")
"""Every ``rejected_<kind>`` the plant counts in ``/diagnostics`` (the gate's and
:func:`~piezoarm_ros.ros.wire.decode_checked`'s)."""


class CommandGate:
    """The acceptance rules above for one plant (``mode`` lockstep or realtime) and their counts."""

    def __init__(self, mode: str, limit_v: float, faults: FaultCounter) -> None:
        self.mode = mode
        self.limit = limit_v
        self.faults = faults
        self.received = 0
        self.accepted = 0
        self.clamped = 0
        self.late = 0
        self.last_step: int | None = None
        """Step tag of the last accepted command (None before the first, or untagged)."""

    def admit(self, tag: int | None, u: np.ndarray, *, running: bool, step: int, awaiting: bool,
              untagged_ok: bool = False) -> np.ndarray | None:
        """The voltages to apply (clamped) for a command tagged ``tag`` (None: untagged,
        :data:`~piezoarm_ros.protocol.MALFORMED`) while the plant is at step ``step`` (``awaiting``:
        lockstep, waiting for its answer; ``untagged_ok``: realtime, the sender rule allows an
        untagged command); None if it is rejected."""
        if not running:
            self.faults.report("rejected_unsolicited", f"command tagged step {tag} while no step is running")
            return None
        if tag is None or tag == MALFORMED:
            if self.mode == "lockstep" or not untagged_ok:
                kind = "untagged" if tag is None else "malformed_tag"
                self.faults.report(f"rejected_{kind}", f"{kind.replace('_', ' ')} command: not applied ("
                                   + ("lockstep applies only the tag of the awaited step)" if self.mode == "lockstep"
                                      else "no untagged_from rule allows its sender)"))
                return None
            tag = None
        if self.mode == "realtime" and tag is not None and not 0 <= tag <= step:
            self.faults.report("rejected_unsolicited", f"command tagged step {tag}, a step not published "
                               f"(the last one is {step}): not applied")
            return None
        if np.abs(u).max(initial=0.0) > self.limit:
            self.clamped += 1
            u = np.clip(u, -self.limit, self.limit)
        if self.mode == "lockstep" and (not awaiting or (tag is not None and tag != step)):
            self.faults.report("rejected_stale", f"command tagged step {tag} while waiting for step "
                               f"{step if awaiting else 'none'}: not applied")
            return None
        self.accepted += 1
        self.last_step = tag
        if self.mode == "realtime" and tag is not None and tag < step:
            self.late += 1
        return u
