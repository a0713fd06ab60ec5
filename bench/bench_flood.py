"""The realtime loop under hostile input (issue 14.5): the longest tick period of a realtime
``piezoarm sim`` (1 kHz, recording) unloaded, under a 20 kHz flood of malformed commands and
under 20 Hz commands of 1e6 doubles (8 MB), measured in the same run, interleaved ``--repeat``
times; each loaded run's ratio to the unloaded run of its repetition, for each plant
``realtime_priority`` given (``--priorities 50,0``: the loop thread under SCHED_FIFO at 50, the
default, and under normal scheduling) and each input path given (``--paths private,private-rclpy-take``:
the nodes' take through rcl into a reused buffer, the default, against rclpy's take).

Run: ``python bench/bench_flood.py [--seconds 4] [--repeat 2] [--priorities 50,0] [--paths private]
[--bags DIR] [--settle 15] [--interface ADDR] [--write FILE]`` (``--bags /dev/shm``: the bags in memory, so that a
run's disk writeback does not fall into the next one). ``--settle`` s pass idle before every
run: a run started right after an 8 MB run had a 40 ms stall, one started 15 s later none
(``RESULTS_flood.md``, session 8). ``--interface 127.0.0.1``: the run's nodes on UDP only (no shared
memory), as ``piezoarm sim --interface`` does.

The flooder is a node in this process on the run's domain (read from the plant's environment),
publishing on ``/piezoarm/piezo_voltages`` from the moment the plant exists. The numbers are the
plant's own histograms from its last ``/diagnostics`` in the bag.
"""
from __future__ import annotations

import argparse
import os
import platform
import statistics
import sys
import tempfile
import threading
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

import numpy as np  # noqa: E402
import rclpy  # noqa: E402
from rclpy.context import Context  # noqa: E402
from rclpy.node import Node  # noqa: E402
from rclpy.serialization import serialize_message  # noqa: E402
from std_msgs.msg import Float64MultiArray, MultiArrayDimension  # noqa: E402

from bench_ros import emit, last_status  # noqa: E402

from piezoarm_ros.launch.process import launched_nodes  # noqa: E402
from piezoarm_ros.launch.sim import run_sim  # noqa: E402
from piezoarm_ros.ros.inputs import INPUT_PATH_ENV  # noqa: E402
from piezoarm_ros.ros.qos import stream_qos  # noqa: E402
from piezoarm_ros.ros.transports import LOOPBACK, Network  # noqa: E402

CONFIG = REPO / "config" / "testbed.yaml"
LOADS = {"unloaded": None, "flood 20 kHz (malformed tags)": (20_000.0, 5), "20 Hz x 8 MB (1e6 doubles)": (20.0, 1_000_000)}


def _message(n: int) -> bytes:
    msg = Float64MultiArray(data=np.zeros(n))
    msg.layout.dim = [MultiArrayDimension(label="u", size=n, stride=n),
                      MultiArrayDimension(label="step=abc", size=1, stride=1)]
    return serialize_message(msg)


def _flooder(rate_hz: float, size: int, stop: threading.Event, sent: list[int]) -> None:
    me = os.getpid()
    while not stop.is_set() and "plant" not in (nodes := launched_nodes(me)):
        time.sleep(0.01)
    if stop.is_set():
        return
    env = Path(f"/proc/{nodes['plant']}/environ").read_bytes().split(b"\0")
    domain = int(next(e for e in env if e.startswith(b"ROS_DOMAIN_ID=")).split(b"=", 1)[1])
    ctx = Context()
    rclpy.init(args=[], context=ctx, domain_id=domain)
    try:
        node = Node("flooder", namespace="/piezoarm", context=ctx)
        pub = node.create_publisher(Float64MultiArray, "piezo_voltages", stream_qos("realtime"))
        data = _message(size)
        burst = max(1, int(rate_hz / 1000))  # messages per ms
        period = burst / rate_hz
        t_next = time.perf_counter()
        while not stop.is_set():
            for _ in range(burst):
                pub.publish(data)
            sent[0] += burst
            t_next += period
            delay = t_next - time.perf_counter()
            if delay > 0:
                time.sleep(delay)
        node.destroy_node()
    finally:
        rclpy.try_shutdown(context=ctx)


def one_run(load: tuple[float, int] | None, seconds: float, out: Path, priority: int,
            path: str = "private", network: Network = LOOPBACK) -> dict[str, float]:
    stop, sent = threading.Event(), [0]
    thread = None
    os.environ[INPUT_PATH_ENV] = path  # the node processes inherit it
    if load is not None:
        thread = threading.Thread(target=_flooder, args=(*load, stop, sent), daemon=True)
        thread.start()
    try:
        run_sim(CONFIG, out, duration_s=seconds, mode="realtime", log=None, timeout_s=seconds * 10 + 60,
                params={"plant": {"realtime_priority": priority}}, network=network)
    finally:
        stop.set()
        if thread is not None:
            thread.join(timeout=30)
    d = last_status(out, ": plant")
    return {"period_max_us": float(d["period_max_us"]), "period_p99_us": float(d["period_p99_us"]),
            "on_time": float(d["ticks_on_time_fraction"]), "overruns": float(d["overruns"]),
            "received": float(d["commands_received"]), "rejected": float(d["commands_rejected"]),
            "dropped": float(d["commands_dropped"]), "sent": float(sent[0])}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=4.0)
    ap.add_argument("--repeat", type=int, default=2)
    ap.add_argument("--priorities", default="50,0",
                    help="plant realtime_priority values, comma-separated (0: normal scheduling)")
    ap.add_argument("--paths", default="private",
                    help=f"input paths ({INPUT_PATH_ENV}), comma-separated: private, private-rclpy-take, public")
    ap.add_argument("--bags", type=Path, default=None, help="directory for the runs' bags (default: the system's temp)")
    ap.add_argument("--settle", type=float, default=15.0, help="idle seconds before every run")
    ap.add_argument("--interface", default=None, help="DDS on this address, UDP only (default: loopback, SHM and UDP)")
    ap.add_argument("--write", type=Path)
    args = ap.parse_args()
    network = LOOPBACK if args.interface is None else Network(interface=args.interface)
    priorities = [int(p) for p in args.priorities.split(",")]
    paths = args.paths.split(",")
    load_avg = " ".join(f"{v:.2f}" for v in os.getloadavg())
    variants = [(prio, path) for path in paths for prio in priorities]
    results: dict[tuple[int, str, str], list[dict[str, float]]] = {(*v, name): [] for v in variants for name in LOADS}
    with tempfile.TemporaryDirectory(prefix="bench-flood-", dir=args.bags) as tmp:
        for rep in range(args.repeat):
            for prio, path in variants:
                for i, (name, load) in enumerate(LOADS.items()):
                    out = Path(tmp) / f"r{rep}_{prio}_{path}_{i}"
                    time.sleep(args.settle)
                    results[prio, path, name].append(one_run(load, args.seconds, out, prio, path, network))
                    print(prio, path, name, results[prio, path, name][-1], flush=True)
                    for f in out.glob("*.mcap"):  # the numbers are read: the 8 MB runs' bags need not stay
                        f.unlink()
    lines = ["# The realtime loop under hostile input (`bench/bench_flood.py`)", "",
             f"Machine: {os.cpu_count()} cores, {platform.processor() or platform.machine()}, host {platform.node()}; "
             f"Python {platform.python_version()}; load average at start {load_avg}.",
             f"Realtime `piezoarm sim` at 1 kHz for {args.seconds:g} s, recording "
             f"(bags in {args.bags or tempfile.gettempdir()}, {args.settle:g} s idle before each run, "
             f"{'shared memory and UDP on loopback' if args.interface is None else 'UDP only on ' + args.interface}); "
             f"{args.repeat} interleaved repetitions.", "",
             "| plant `realtime_priority` | input path | load | longest tick period, µs (each) | ratio to the unloaded run of the "
             "same priority and repetition (each) | p99 period, µs | ticks on time | sent / received / rejected / "
             "dropped (last repetition) |",
             "|---|---|---|---|---|---|---|---|"]
    for (prio, path, name), runs in results.items():
        base = [r["period_max_us"] for r in results[prio, path, "unloaded"]]
        ratios = [r["period_max_us"] / b for r, b in zip(runs, base)]
        last = runs[-1]
        each = ", ".join(f"{r['period_max_us']:.0f}" for r in runs)
        lines.append(f"| {prio if prio else '0 (normal scheduling)'} | {path} | {name} | {each} | "
                     f"**{max(ratios):.2f}** max ({', '.join(f'{x:.2f}' for x in ratios)}) | "
                     f"{statistics.median(r['period_p99_us'] for r in runs):.0f} | "
                     f"{statistics.median(r['on_time'] for r in runs):.3f} | "
                     f"{last['sent']:.0f} / {last['received']:.0f} / {last['rejected']:.0f} / {last['dropped']:.0f} |")
    lines += ["", "Target: the longest tick period under each load ≤ 2x the unloaded run's (issue 14.5). "
              "`dropped`: commands that never reached the plant's callback, from the gaps in each "
              "publisher's sequence numbers (overwritten in the depth-1 reader, or lost on the way: a "
              "fragmented 8 MB sample not received whole); per publisher on `private`, on the other paths "
              "only while one publisher is matched, so not with the flooder matched (see `ros/inputs.py`). "
              "`received` + `dropped` < `sent`: the flooder's messages after its last one received "
              "(no later one shows their gap), or gaps not countable."]
    emit(lines, args.write)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
