"""``piezoarm sim``: plant, controller and recorder as three ROS 2 processes, one recorded run.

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

A killed process is noticed by its DDS peers when its participant's lease expires: 20 s with
Fast DDS's defaults, during which a lockstep plant publishing to a killed recorder's KEEP_ALL
readers is blocked. The launcher's runs use a lease of :data:`PARTICIPANT_LEASE_S` (3 s,
announced every 0.5 s: the defaults' ratio) through a Fast DDS XML profile
(``FASTRTPS_DEFAULT_PROFILES_FILE``, :func:`fastdds_profile`) unless the environment names a
profile of its own.
"""
from __future__ import annotations

import argparse
import collections
import ctypes
import fcntl
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any


from .core.config import Config, load_config
from .core.lqr import design_lqr
from .core.model import build_model
from .core.simulate import Summary, summarize_arrays, summary_table
from .errors import BagError, ConfigError, NodeFailure
from .nodes import PLANT_RUNNING

NODES = ("recorder", "controller", "plant")  # start order; stop order: plant, controller, recorder
DOMAIN_IDS = range(10, 102)  # 0-101 are the safe ROS domain ids on Linux; leave 0-9 to others
LOCK_DIR = Path(tempfile.gettempdir()) / "piezoarm_ros-domains"
NAMESPACE = "/piezoarm"
STOP_TIMEOUTS_S = {"plant": (5.0, 3.0), "controller": (5.0, 3.0), "recorder": (30.0, 10.0)}
"""Per node: seconds to wait after SIGINT, then after SIGTERM, before SIGKILL."""
TAIL_LINES = 30
NICENESS = {"recorder": 10}
"""Nice value added to a node's process: the recorder has slack (its queues hold what it has
not taken yet), the control loop has none, so on a small machine the loop gets the CPU first."""
PARTICIPANT_LEASE_S = 3.0
"""DDS participant lease of the launcher's runs (s): a killed node is noticed within this."""
LEASE_ANNOUNCEMENT_S = 0.5
"""How often each participant announces it is alive (s); the lease tolerates 5 missed ones."""
PROFILE_ENV = ("FASTRTPS_DEFAULT_PROFILES_FILE", "FASTDDS_DEFAULT_PROFILES_FILE")
"""The environment variables naming a Fast DDS XML profile (2.x, 3.x)."""


# --------------------------------------------------------------------------- domains

def _last_claimed(domain_id: int) -> float:
    """When a domain's lock file was last claimed (its mtime; 0 if never)."""
    try:
        return (LOCK_DIR / f"{domain_id}.lock").stat().st_mtime
    except OSError:
        return 0.0


class DomainLease:
    """An exclusive claim on a ROS domain id among the runs of this machine.

    The claim is an ``flock`` on ``LOCK_DIR/<id>.lock``, held until :meth:`release` (or the
    process ends, even by SIGKILL), so concurrent ``piezoarm sim`` runs and test sessions never
    share a domain. With ``domain_id`` given, that id is claimed (:class:`ConfigError` if another
    run holds it); otherwise the free one in :data:`DOMAIN_IDS` claimed least recently.
    """

    def __init__(self, domain_id: int | None = None) -> None:
        LOCK_DIR.mkdir(parents=True, exist_ok=True)
        if domain_id is not None and not 0 <= domain_id <= 232:
            raise ConfigError(f"--domain-id: {domain_id} is not allowed (allowed: 0 to 232)")
        # least recently claimed first: a domain just given back may still have the last run's
        # nodes on it for a few seconds (a killed launcher's children exit after it)
        candidates = [domain_id] if domain_id is not None else sorted(DOMAIN_IDS, key=_last_claimed)
        for candidate in candidates:
            fh = open(LOCK_DIR / f"{candidate}.lock", "a+")  # noqa: SIM115 -- held for the lease
            try:
                fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError:
                fh.close()
                continue
            fh.seek(0)
            fh.truncate()
            fh.write(f"{os.getpid()}\n")
            fh.flush()
            self.domain_id: int = candidate
            self._fh: IO[str] | None = fh
            return
        if domain_id is not None:
            raise ConfigError(f"--domain-id: domain {domain_id} is in use by another piezoarm run")
        raise ConfigError(f"no free ROS domain id in {DOMAIN_IDS.start}-{DOMAIN_IDS.stop - 1} (all claimed under {LOCK_DIR})")

    def release(self) -> None:
        """Give the domain back (safe to call twice)."""
        if self._fh is not None:
            fcntl.flock(self._fh, fcntl.LOCK_UN)
            self._fh.close()
            self._fh = None

    def __enter__(self) -> DomainLease:
        return self

    def __exit__(self, *exc: object) -> None:
        self.release()


def _duration_xml(seconds: float) -> str:
    sec, nanosec = divmod(round(seconds * 1e9), 1_000_000_000)
    return f"<sec>{sec}</sec><nanosec>{nanosec}</nanosec>"


FASTDDS_PROFILE = f"""<?xml version="1.0" encoding="UTF-8" ?>
<!-- written by piezoarm_ros.launch: the participant lease of piezoarm sim's runs -->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <participant profile_name="piezoarm_participant" is_default_profile="true">
    <rtps>
      <builtin>
        <discovery_config>
          <leaseDuration>{_duration_xml(PARTICIPANT_LEASE_S)}</leaseDuration>
          <leaseAnnouncement>{_duration_xml(LEASE_ANNOUNCEMENT_S)}</leaseAnnouncement>
        </discovery_config>
      </builtin>
    </rtps>
  </participant>
</profiles>
"""


def fastdds_profile() -> Path:
    """The Fast DDS XML profile of the launcher's runs (:data:`FASTDDS_PROFILE`), written once
    under :data:`LOCK_DIR` (replaced atomically when its content differs)."""
    path = LOCK_DIR / "fastdds_profile.xml"
    try:
        if path.read_text() == FASTDDS_PROFILE:
            return path
    except OSError:
        pass
    LOCK_DIR.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f"{path.name}.{os.getpid()}.tmp")
    tmp.write_text(FASTDDS_PROFILE)
    os.replace(tmp, path)
    return path


def ros_env(domain_id: int, base: dict[str, str] | None = None) -> dict[str, str]:
    """The environment of a run's processes: its domain, discovery on localhost only, the
    short participant lease (:func:`fastdds_profile`) unless a profile is named already."""
    env = dict(os.environ if base is None else base)
    env.update({"ROS_DOMAIN_ID": str(domain_id), "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST",
                "PYTHONUNBUFFERED": "1"})
    env.pop("ROS_STATIC_PEERS", None)
    env.pop("ROS_LOCALHOST_ONLY", None)
    if not any(env.get(name) for name in PROFILE_ENV):
        env[PROFILE_ENV[0]] = str(fastdds_profile())
    return env


def launched_nodes(launcher_pid: int) -> dict[str, int]:
    """The node processes a launcher process started, by node name (Linux ``/proc``): the
    children of ``launcher_pid`` running ``-m piezoarm_ros.nodes.<name>``."""
    found: dict[str, int] = {}
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            stat = (entry / "stat").read_text()
            cmdline = (entry / "cmdline").read_bytes().split(b"\0")
        except OSError:  # gone meanwhile
            continue
        if int(stat.rsplit(")", 1)[1].split()[1]) != launcher_pid:  # the field after the name: state, ppid
            continue
        modules = [arg.decode(errors="replace") for flag, arg in zip(cmdline, cmdline[1:]) if flag == b"-m"]
        if modules and modules[0].startswith("piezoarm_ros.nodes."):
            found[modules[0].rsplit(".", 1)[1]] = int(entry.name)
    return found


# --------------------------------------------------------------------------- processes

def nodes_params_file() -> Path:
    """``config/nodes.yaml`` of the source tree, or of the installed package's share directory."""
    here = Path(__file__).resolve().parents[1] / "config" / "nodes.yaml"
    if here.is_file():
        return here
    try:
        from ament_index_python.packages import get_package_share_directory

        return Path(get_package_share_directory("piezoarm_ros")) / "config" / "nodes.yaml"
    except (ImportError, LookupError) as exc:
        raise ConfigError(f"cannot find the node parameter file nodes.yaml ({exc})") from None


def node_command(node: str, params: dict[str, Any], namespace: str = NAMESPACE,
                 params_file: Path | None = None) -> list[str]:
    """``python -m piezoarm_ros.nodes.<node> --ros-args ...``: the parameter file, then ``params``
    (later wins), then the namespace."""
    cmd = [sys.executable, "-m", f"piezoarm_ros.nodes.{node}", "--ros-args"]
    if params_file is not None:
        cmd += ["--params-file", str(params_file)]
    for name, value in params.items():
        cmd += ["-p", f"{name}:={_ros_value(value)}"]
    return cmd + ["-r", f"__ns:={namespace}"]


def _ros_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return repr(value)
    if isinstance(value, (list, tuple)):
        return "[" + ",".join(str(v) for v in value) + "]"
    return str(value)


def _child_setup(niceness: int) -> Any:
    """What runs in a child between fork and exec: on Linux, SIGTERM when the launcher dies
    (``PR_SET_PDEATHSIG``); the node's nice value."""

    def setup() -> None:  # pragma: no cover -- runs in the child
        if sys.platform.startswith("linux"):
            try:
                ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)
            except OSError:
                pass
        if niceness:
            try:
                os.nice(niceness)
            except OSError:
                pass

    return setup


class NodeProcess:
    """One launched node: its process, and its output forwarded line by line with a prefix.

    :attr:`running` is set when the node prints a line containing ``running_mark`` (the plant's
    :data:`~piezoarm_ros.nodes.PLANT_RUNNING`: its run has started).
    """

    def __init__(self, name: str, cmd: list[str], env: dict[str, str], sink: IO[str] | None,
                 niceness: int = 0, running_mark: str | None = None) -> None:
        self.name = name
        self.tail: collections.deque[str] = collections.deque(maxlen=TAIL_LINES)
        self.running = threading.Event()
        self._mark = running_mark
        self.proc = subprocess.Popen(
            cmd, env=env, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
            text=True, bufsize=1, start_new_session=True, preexec_fn=_child_setup(niceness),
        )
        self._sink = sink
        self._reader = threading.Thread(target=self._forward, name=f"{name}-output", daemon=True)
        self._reader.start()

    def _forward(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            line = line.rstrip("\n")
            self.tail.append(line)
            if self._mark is not None and self._mark in line:
                self.running.set()
            if self._sink is not None:
                try:
                    print(f"[{self.name}] {line}", file=self._sink, flush=True)
                except (ValueError, OSError):
                    pass

    @property
    def returncode(self) -> int | None:
        return self.proc.poll()

    def stop(self) -> int:
        """SIGINT, then SIGTERM, then SIGKILL, each after its timeout; the exit code."""
        t_int, t_term = STOP_TIMEOUTS_S[self.name]
        for sig, wait in ((signal.SIGINT, t_int), (signal.SIGTERM, t_term), (signal.SIGKILL, 5.0)):
            if self.proc.poll() is not None:
                break
            try:
                self.proc.send_signal(sig)
                self.proc.wait(timeout=wait)
            except subprocess.TimeoutExpired:
                continue
            except ProcessLookupError:
                break
        code = self.proc.wait()
        self._reader.join(timeout=2.0)
        return code

    def failure(self, how: str, code: int) -> NodeFailure:
        """A :class:`NodeFailure` naming this node, how it ended and its last error line."""
        ended = f"killed by {signal.Signals(-code).name}" if code < 0 else f"exited with code {code}"
        errors = [ln.strip() for ln in self.tail if "ERROR" in ln or "FATAL" in ln or "Traceback" in ln]
        return NodeFailure(f"{self.name} {how}{ended}" + (f": {errors[-1]}" if errors else ""))


# --------------------------------------------------------------------------- the run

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
    from .tools.report import load_run

    run = load_run(bag, cfg, warn=None)
    return summarize_arrays(label, run.displacement, run.voltages)


@contextmanager
def _signals_as_interrupt() -> Iterator[None]:
    """While running, SIGINT and SIGTERM to the launcher raise KeyboardInterrupt (main thread
    only), even where SIGINT was ignored at start (a background job of a script): the launcher
    owns its children and must stop them."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def handler(signum: int, frame: Any) -> None:
        raise KeyboardInterrupt

    previous = {sig: signal.signal(sig, handler) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for sig, old in previous.items():
            signal.signal(sig, old)


def run_sim(
    config: str | os.PathLike[str], out: str | os.PathLike[str], *, duration_s: float | None = None,
    mode: str = "lockstep", control: bool = True, domain_id: int | None = None,
    baseline: str | os.PathLike[str] | None = None, params: dict[str, dict[str, Any]] | None = None,
    log: IO[str] | None = sys.stderr, timeout_s: float | None = None,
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
        from .bag import BagReader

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
    with DomainLease(domain_id) as lease, _signals_as_interrupt():
        env = ros_env(lease.domain_id)
        procs: dict[str, NodeProcess] = {}
        try:
            for node in NODES:
                procs[node] = NodeProcess(node, node_command(node, node_params[node], params_file=params_file), env, log,
                                          NICENESS.get(node, 0), PLANT_RUNNING if node == "plant" else None)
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
    wall = time.monotonic() - t0
    from .bag import BagReader

    with BagReader(out_dir) as reader:
        counts = {t: i.message_count for t, i in reader.topics.items()}
    summary = bag_summary(out_dir, "controlled" if control else "uncontrolled", cfg)
    base = bag_summary(baseline, f"baseline {Path(baseline).name}"[:22], cfg) if baseline is not None else None
    table = summary_table([base, summary] if base else [summary], baseline=base)
    return SimResult(out_dir, lease.domain_id, codes, counts, summary, base, wall, table)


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
            if not procs["plant"].running.is_set():
                return procs["controller"].failure("ended before the plant finished: ", code)
            lost = procs["controller"].failure("ended during the run: ", code)
            lost = NodeFailure(f"{lost}; the run went on without it")
            if log is not None:
                print(f"[launch] {lost}", file=log, flush=True)
        if timeout_s is not None and time.monotonic() - start > timeout_s:
            return NodeFailure(f"plant: the run did not finish within {timeout_s:g} s")
        time.sleep(0.05)
    return lost


# --------------------------------------------------------------------------- CLI

def register(sub: argparse._SubParsersAction) -> None:
    """Add ``piezoarm sim``."""
    p = sub.add_parser("sim", help="run plant, controller and recorder as ROS 2 processes; record a bag",
                       description=__doc__.split("\n\n")[0])
    p.add_argument("--config", required=True, help="model YAML (e.g. config/testbed.yaml)")
    p.add_argument("--duration", type=float, help="simulated time in s (default: the configuration's)")
    p.add_argument("--mode", choices=("lockstep", "realtime"), default="lockstep",
                   help="lockstep: as fast as the loop goes, identical bags; realtime: 1/dt wall-clock ticks")
    p.add_argument("--control", choices=("on", "off"), default="on", help="off: zero volts (the baseline)")
    p.add_argument("--out", required=True, help="bag directory to create, e.g. runs/controlled")
    p.add_argument("--domain-id", type=int, help="ROS domain id (default: a free one)")
    p.add_argument("--baseline", help="bag of an earlier run (e.g. --control off): print the ratios to it")
    p.add_argument("--param", action="append", default=[], metavar="NODE.NAME=VALUE",
                   help="extra node parameter, e.g. plant.clock_every=10 (repeatable)")
    p.add_argument("--quiet", action="store_true", help="do not forward the nodes' output")
    p.set_defaults(func=cmd_sim)


def _parse_params(items: list[str]) -> dict[str, dict[str, Any]]:
    import yaml

    out: dict[str, dict[str, Any]] = {}
    for item in items:
        key, sep, value = item.partition("=")
        node, dot, name = key.partition(".")
        if not sep or not dot or not name:
            raise ConfigError(f"--param: {item!r} is not allowed (allowed: NODE.NAME=VALUE)")
        out.setdefault(node, {})[name] = yaml.safe_load(value)
    return out


def cmd_sim(args: argparse.Namespace) -> int:
    result = run_sim(
        args.config, args.out, duration_s=args.duration, mode=args.mode, control=args.control == "on",
        domain_id=args.domain_id, baseline=args.baseline, params=_parse_params(args.param),
        log=None if args.quiet else sys.stderr,
    )
    counts = ", ".join(f"{t} {n}" for t, n in sorted(result.counts.items()))
    print(f"bag: {result.out} (domain {result.domain_id}, {result.wall_s:.1f} s wall): {counts}")
    print(result.table)
    return 0
