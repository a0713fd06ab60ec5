"""The run of ``piezoarm sim``: plant, controller and recorder as three ROS 2 processes, one recorded run.

A plain Python launcher (no ``launch`` package): :func:`run_sim` starts
``python -m piezoarm_ros.nodes.<node> --ros-args ...`` for the recorder, the controller and the
plant, on a ROS domain of their own (:class:`DomainLease`: a free one unless given) with
discovery limited to this machine (``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``). The children
run in their own session (a Ctrl-C reaches the launcher only, which then stops them in order)
and get SIGTERM if the launcher dies. Their output is forwarded to stderr, each line prefixed
with the node's name.

The launcher waits for the plant to finish its ``--duration``, then stops the controller and,
last, the recorder (SIGINT; SIGTERM and SIGKILL after timeouts), so the bag holds the whole run.
A node that exits early or with an error makes the run end with
:class:`~piezoarm_ros.errors.NodeFailure` naming it (exit code 4):

- the **controller** ending once the plant's run has started (e.g. killed): the run goes on
  without it, recorded to the end: in realtime the plant's watchdog drops the voltages to zero
  (``applied_voltages`` in the bag shows it, the last ``piezo_voltages`` message is the moment),
  in lockstep the plant gives up after its ``command_timeout_s``. The failure is reported when
  the plant has finished and the bag is closed. Before the run started (a bad parameter, a
  failed design), it ends the run at once: the plant would wait for it forever;
- the **recorder** ending: the run is stopped at once (nothing would record the rest); the bag
  up to its last flush (at most ``flush_period_s`` = 1 s old) is completed with
  ``piezoarm bag recover OUT``;
- the **plant** failing: the others are stopped.

Ctrl-C stops every child, finishes the bag and ends with exit code 130. Finally the run's
summary is read back from the bag (tip RMS and peak displacement in X and Y, peak voltage),
with the ratios to a ``--baseline`` bag when one is given.

The run's DDS environment (domain, localhost discovery, a short participant lease) is
:mod:`piezoarm_ros.launch.dds`; the processes are :mod:`piezoarm_ros.launch.process`. The launcher
knows the plant's run has started when the plant creates its ready file
(:data:`~piezoarm_ros.nodes.READY_FILE_ENV`).
"""
from __future__ import annotations

import os
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

from ..analysis.runs import run_summary
from ..bag import BagReader
from ..core.config import Config, load_config
from ..core.lqr import design_lqr
from ..core.model import build_model
from ..core.simulate import Summary, summary_table
from ..errors import BagError, ConfigError, NodeFailure
from ..ros.stop import StopRequest, stop_signals
from .dds import ros_env
from .lease import DomainLease
from .process import NodeProcess, node_command, nodes_params_file

NODES = ("recorder", "controller", "plant")  # start order; stop order: plant, controller, recorder
NICENESS = {"recorder": 10}
"""Nice value added to a node's process: the recorder has slack (its queues hold what it has
not taken yet), the control loop has none, so on a small machine the loop gets the CPU first."""


@dataclass(frozen=True)
class SimResult:
    """What a run left: the bag, the exit codes, the counts and the summary."""

    out: Path
    domain_id: int
    exit_codes: dict[str, int]
    counts: dict[str, int]
    summary: Summary
    baseline: Summary | None
    wall_s: float
    table: str = field(repr=False)


def bag_summary(bag: str | os.PathLike[str], label: str, cfg: Config) -> Summary:
    """The summary of a recorded run of configuration ``cfg`` (read as ``piezoarm report`` reads it)."""
    return run_summary(bag, label, cfg)


def run_sim(
    config: str | os.PathLike[str], out: str | os.PathLike[str], *, duration_s: float | None = None,
    mode: str = "lockstep", control: bool = True, domain_id: int | None = None,
    baseline: str | os.PathLike[str] | None = None, params: dict[str, dict[str, Any]] | None = None,
    log: IO[str] | None = sys.stderr, timeout_s: float | None = None, compose: bool = False,
) -> SimResult:
    """Run plant, controller and recorder as three processes and record the run into ``out``.

    Parameters
    ----------
    config
        The model YAML (e.g. ``config/testbed.yaml``); checked here first, so a bad file is one
        :class:`ConfigError` line before anything starts.
    out
        The bag directory to create.
    duration_s
        Simulated time (s); default: the configuration's ``simulation.duration_s``.
    mode
        ``lockstep`` or ``realtime``.
    control
        False runs the controller with ``control_enabled: false`` (zero volts).
    domain_id
        ROS domain of the run; default: a free one (:class:`DomainLease`).
    baseline
        A bag of an earlier run of the same configuration (e.g. the uncontrolled one): the table
        gets the ratios to it.
    params
        Extra node parameters, ``{"plant": {"clock_every": 10}, ...}``; they override
        ``config/nodes.yaml`` and the launcher's own.
    log
        Where the nodes' output goes (prefixed with their names); None drops it.
    timeout_s
        Wall-time limit of the run (None: none; the plant's own timeouts still apply).
    compose
        Run the three nodes in one process on one executor (:mod:`piezoarm_ros.launch.compose`)
        instead of three processes: same topics and bag, a faster lockstep loop.

    Raises
    ------
    ConfigError, DesignError, BagError
        Before anything starts, for a bad configuration, design or output directory.
    NodeFailure
        When a node exits early or with an error; the message names it.
    KeyboardInterrupt
        On Ctrl-C (or SIGTERM), after every child has stopped and the bag is finished.
    """
    if mode not in ("lockstep", "realtime"):
        raise ConfigError(f"--mode: {mode!r} is not allowed (allowed: lockstep, realtime)")
    cfg = load_config(config)
    model = build_model(cfg)
    if control:
        design_lqr(model)
    duration = cfg.simulation.duration_s if duration_s is None else float(duration_s)
    if not duration > 0:
        raise ConfigError(f"--duration: {duration_s!r} is not allowed (allowed: a number > 0)")
    out_dir = Path(out)
    if out_dir.exists() and (not out_dir.is_dir() or any(out_dir.iterdir())):
        raise BagError(f"{out_dir}: exists and is not an empty directory (choose another --out)")
    if baseline is not None:
        BagReader(baseline).close()  # a bad baseline bag fails now, not after the run
    cfg_path = str(Path(config).resolve())
    node_params: dict[str, dict[str, Any]] = {
        "recorder": {"output": str(out_dir.resolve())},
        "controller": {"config": cfg_path, "mode": mode, "control_enabled": bool(control)},
        "plant": {"config": cfg_path, "mode": mode, "duration_s": duration, "wait_for_recorder": True},
    }
    for node, extra in (params or {}).items():
        if node not in node_params:
            raise ConfigError(f"--param: unknown node {node!r} (allowed: {', '.join(NODES)})")
        node_params[node].update(extra)
    params_file = nodes_params_file()
    t0 = time.monotonic()
    if compose:  # one process for the three nodes (launch.compose)
        from .compose import run_container

        domain, codes = run_container(node_params, params_file, out_dir, domain_id, log, timeout_s)
        return sim_result(out_dir, cfg, control, baseline, domain, codes, time.monotonic() - t0)
    # SIGINT and SIGTERM to the launcher raise KeyboardInterrupt: it owns its children and must stop them
    with DomainLease(domain_id) as lease, stop_signals(StopRequest(interrupt=True)), \
            tempfile.TemporaryDirectory(prefix="piezoarm-run-") as run_dir:
        env = ros_env(lease.domain_id)
        procs: dict[str, NodeProcess] = {}
        try:
            for node in NODES:
                procs[node] = NodeProcess(node, node_command(node, node_params[node], params_file=params_file), env, log,
                                          NICENESS.get(node, 0),
                                          Path(run_dir) / "plant.ready" if node == "plant" else None)
            failure = _wait_for_plant(procs, timeout_s, log)
            early = {node: procs[node].returncode for node in ("controller", "recorder")}
            codes = _stop_in_order(procs)
        except BaseException:  # Ctrl-C (KeyboardInterrupt) or a launcher error: stop everything, in order
            _stop_in_order(procs)
            raise
        for node in ("controller", "recorder"):
            if failure is None and early[node] is not None:
                failure = procs[node].failure("ended before the plant finished: ", early[node])
            elif failure is None and codes[node] != 0:
                failure = procs[node].failure("", codes[node])
        if codes["plant"] != 0:
            plant_failure = procs["plant"].failure("", codes["plant"])
            failure = plant_failure if failure is None else NodeFailure(f"{failure}; {plant_failure}")
        if failure is not None:
            if not (out_dir / "metadata.yaml").is_file():
                failure = NodeFailure(f"{failure}; the bag is incomplete: `piezoarm bag recover {out_dir}` "
                                      "completes it up to the recorder's last flush")
            raise failure
    return sim_result(out_dir, cfg, control, baseline, lease.domain_id, codes, time.monotonic() - t0)


def sim_result(out_dir: Path, cfg: Config, control: bool, baseline: str | os.PathLike[str] | None,
               domain_id: int, codes: dict[str, int], wall: float) -> SimResult:
    """The :class:`SimResult` of a finished run: the counts and the summary read back from the bag."""
    with BagReader(out_dir) as reader:
        counts = {t: i.message_count for t, i in reader.topics.items()}
    summary = bag_summary(out_dir, "controlled" if control else "uncontrolled", cfg)
    base = bag_summary(baseline, f"baseline {Path(baseline).name}"[:22], cfg) if baseline is not None else None
    table = summary_table([base, summary] if base else [summary], baseline=base)
    return SimResult(out_dir, domain_id, codes, counts, summary, base, wall, table)


def _stop_in_order(procs: dict[str, NodeProcess]) -> dict[str, int]:
    """Stop the plant, then the controller, then (last, so the bag holds everything) the
    recorder; their exit codes. Nodes that have exited already are only collected."""
    return {node: procs[node].stop() for node in ("plant", "controller", "recorder") if node in procs}


def _wait_for_plant(procs: dict[str, NodeProcess], timeout_s: float | None,
                    log: IO[str] | None) -> NodeFailure | None:
    """Wait for the plant to exit; the failure to report, if any (see the module docstring).

    Returns at once when the recorder ends, when the controller ends before the plant's run
    started, or when ``timeout_s`` (wall s) passes. A controller ending during the run is
    announced on ``log`` and returned once the plant has exited.
    """
    start = time.monotonic()
    lost: NodeFailure | None = None
    while procs["plant"].returncode is None:
        code = procs["recorder"].returncode
        if code is not None:
            return procs["recorder"].failure("ended before the plant finished: ", code)
        code = procs["controller"].returncode
        if code is not None and lost is None:
            if not procs["plant"].ready():
                return procs["controller"].failure("ended before the plant finished: ", code)
            lost = procs["controller"].failure("ended during the run: ", code)
            lost = NodeFailure(f"{lost}; the run went on without it")
            if log is not None:
                print(f"[launch] {lost}", file=log, flush=True)
        if timeout_s is not None and time.monotonic() - start > timeout_s:
            return NodeFailure(f"plant: the run did not finish within {timeout_s:g} s")
        time.sleep(0.05)
    return lost
