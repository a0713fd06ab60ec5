"""What the plant reports in ``/diagnostics`` and its end-of-run figures.

Counts per command stream and rejection kind (so a bag can be checked against what was sent),
the watchdog, and in realtime the tick timing and the round trip. In lockstep the message is
stamped ``k dt`` and holds no wall-clock figure (a lockstep bag is the same file every run); the
wall-clock figures (steps/s, round trip) go to ``run_report`` instead.
"""
from __future__ import annotations

import math
import time

from diagnostic_msgs.msg import DiagnosticStatus

from ..protocol import DIAGNOSTICS_TYPE
from ..ros.diagnostics import diagnostic_array, diagnostic_status
from ..ros.wire import zero_padded
from .commands import REJECTED_KINDS

ON_TIME_US = 500.0
"""A realtime tick within this of its time counts as on time (µs)."""


class PlantDiagnostics:
    """Mixed into :class:`~piezoarm_ros.nodes.plant.Plant`: its counters, read and published."""

    def wall_figures(self) -> dict[str, object]:
        """The run's wall-clock figures (not in a lockstep bag: they differ run to run)."""
        wall = self.wall_s if self.finished else time.perf_counter() - self._run_started
        return {"mode": self.params.mode, "steps": self.k, "sim_time_s": self.k * self.dt, "run_wall_s": wall,
                "steps_per_s": self.k / wall if wall > 0 else math.nan,
                "round_trip_p50_us": self.rtt_us.percentile(50), "round_trip_p99_us": self.rtt_us.percentile(99),
                "round_trip_max_us": self.rtt_us.max_us, "round_trips": self.rtt_us.count}

    def diagnostics_values(self) -> dict[str, object]:
        """Everything ``/diagnostics`` reports, by key (times in µs)."""
        values: dict[str, object] = {
            "mode": self.params.mode, "step": self.k, "sim_time_s": self.k * self.dt, "steps_total":
            self.n_steps if self.n_steps is not None else "unbounded", "overruns": self.overruns,
            "commands_received": self.commands.received, "commands_accepted": self.commands.accepted,
            "commands_rejected": self.faults.total(),
            "commands_clamped": self.commands.clamped, "commands_late": self.commands.late,
            "watchdog": "fired" if self.watchdog_fired else "ok", "watchdog_trips": self.watchdog_trips,
            "command_timeout_s": self.timeout,
            "last_command_step": "none" if self.commands.last_step is None else self.commands.last_step,
            "input_path": self.inputs.path,
            **self.streams.diagnostics(),
            "commands_dropped": self._sub_cmd.dropped, "commands_dropped_exact": self._sub_cmd.dropped_exact,
            **({"torques_dropped": self._sub_torque.dropped} if self._sub_torque is not None else {}),
        }
        for kind in REJECTED_KINDS:
            values[f"rejected_{kind}"] = self.faults.counts.get(f"rejected_{kind}", 0)
        if self.params.mode == "realtime":
            values.update({
                "ticks": self.lateness_us.count,
                "ticks_on_time_fraction": self.lateness_us.fraction_at_most(ON_TIME_US),
                "period_p50_us": self.period_us.percentile(50), "period_p99_us": self.period_us.percentile(99),
                "period_max_us": self.period_us.max_us,
            })
        if self.params.mode == "lockstep":  # simulated time only: the wall figures go to run_report
            values.update({f"published {topic}": n for topic, n in sorted(self.published_counts().items())})
            return values
        if self.running:
            wall = self.wall_s if self.finished else time.perf_counter() - self._run_started
            values.update({"run_wall_s": wall, "steps_per_s": self.k / wall if wall > 0 else math.nan})
        values.update({"round_trip_p50_us": self.rtt_us.percentile(50), "round_trip_p99_us":
                       self.rtt_us.percentile(99), "round_trip_max_us": self.rtt_us.max_us,
                       "round_trips": self.rtt_us.count})
        values.update({f"published {topic}": n for topic, n in sorted(self.published_counts().items())})
        return values

    def _diagnostics_tick(self) -> None:
        """The wall timer: realtime always; lockstep only while waiting for the peers and not
        for a recorder (a recorded lockstep run has diagnostics at simulated times only)."""
        if self.params.mode == "realtime" or not (self.running or self.params.wait_for_recorder):
            self._publish_diagnostics()

    def _publish_diagnostics(self) -> None:
        if self.watchdog_fired:
            level, text = DiagnosticStatus.WARN, f"watchdog fired: no command for {self.timeout * 1e3:g} ms, zero volts"
        elif self.finished:
            level, text = DiagnosticStatus.OK, "finished"
        elif not self.running:
            level, text = DiagnosticStatus.OK, "waiting for peers"
        else:
            level, text = DiagnosticStatus.OK, "running"
        msg = diagnostic_array(self, self.k * self.dt_ns if self.params.mode == "lockstep" else None,
                               diagnostic_status(f"{self.get_fully_qualified_name()}: plant", level, text,
                                                 self.diagnostics_values()))
        self.publish_waiting(self._pub_diag, zero_padded(DIAGNOSTICS_TYPE, msg), give_up_s=1.0)
