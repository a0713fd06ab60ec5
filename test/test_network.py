"""DDS bound to loopback by default, and the stack across a network link (issue 12, part 3).

The network test needs root and network namespaces (skipped with the reason otherwise): two
namespaces joined by a veth pair with addresses of their own (10.231.0.1/30 and .2, contacted by
nothing else), the plant and the recorder in one, the controller in the other; the bag of a
2 s lockstep run across that link must equal a one-host run's, payload for payload.
"""
from __future__ import annotations

import os
import subprocess
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from conftest import TESTBED, wait_for_line

from piezoarm_ros.bag import BagReader
from piezoarm_ros.launch.network import Network, Placement
from piezoarm_ros.launch.sim import run_sim

ADDR_A, ADDR_B = "10.231.0.1", "10.231.0.2"


def udp_bound_addresses(pid: int) -> set[str]:
    """Local addresses of the UDP sockets of process ``pid`` (``ss -ulpn``)."""
    out = subprocess.run(["ss", "-ulpnH"], capture_output=True, text=True, check=True).stdout
    return {line.split()[3].rsplit(":", 1)[0] for line in out.splitlines() if f"pid={pid}," in line}


def test_a_default_node_binds_udp_on_loopback_only(start_node: Any) -> None:
    node = start_node("controller", config=str(TESTBED))
    wait_for_line(node, "LQR designed")
    time.sleep(1.0)  # the participant's transports are open by now; discovery is running
    bound = udp_bound_addresses(node.proc.pid)
    assert bound, "no UDP socket found for the node (is ss reporting processes?)"
    assert bound == {"127.0.0.1"}, bound


def _ip(*args: str) -> None:
    subprocess.run(["ip", *args], check=True, capture_output=True, text=True, timeout=10)


@pytest.fixture
def veth_pair() -> Iterator[tuple[str, str]]:
    """Two network namespaces joined by a veth pair (ADDR_A in the first, ADDR_B in the second),
    removed afterwards, also on failure."""
    if os.geteuid() != 0:
        pytest.skip("network namespaces need root")
    tag = f"{os.getpid() % 100000}"
    ns_a, ns_b = f"piezoarm-a{tag}", f"piezoarm-b{tag}"
    made: list[str] = []
    try:
        for ns in (ns_a, ns_b):
            try:
                _ip("netns", "add", ns)
            except subprocess.CalledProcessError as exc:
                pytest.skip(f"cannot create a network namespace here: {exc.stderr.strip()}")
            made.append(ns)
        _ip("link", "add", f"pza{tag}", "type", "veth", "peer", "name", f"pzb{tag}")
        _ip("link", "set", f"pza{tag}", "netns", ns_a)
        _ip("link", "set", f"pzb{tag}", "netns", ns_b)
        for ns, dev, addr in ((ns_a, f"pza{tag}", ADDR_A), (ns_b, f"pzb{tag}", ADDR_B)):
            _ip("-n", ns, "addr", "add", f"{addr}/30", "dev", dev)
            _ip("-n", ns, "link", "set", dev, "up")
            _ip("-n", ns, "link", "set", "lo", "up")
        yield ns_a, ns_b
    finally:
        for ns in made:  # deleting a namespace deletes its end of the veth pair, and so the pair
            subprocess.run(["ip", "netns", "del", ns], capture_output=True, timeout=10)


def payloads(bag: Path) -> dict[str, list[bytes]]:
    with BagReader(bag) as reader:
        out: dict[str, list[bytes]] = {t: [] for t in reader.topics}
        for msg in reader.messages():
            out[msg.topic].append(msg.data)
    return out


def test_lockstep_across_a_veth_pair_equals_the_one_host_run(veth_pair: tuple[str, str], tmp_path: Path) -> None:
    ns_a, ns_b = veth_pair
    here = Placement(("ip", "netns", "exec", ns_a), Network(ADDR_A, (ADDR_B,)))
    there = Placement(("ip", "netns", "exec", ns_b), Network(ADDR_B, (ADDR_A,)))
    split = run_sim(TESTBED, tmp_path / "split" / "run", duration_s=2.0, log=None, timeout_s=150,
                    placement={"plant": here, "recorder": here, "controller": there})
    local = run_sim(TESTBED, tmp_path / "local" / "run", duration_s=2.0, log=None, timeout_s=150)
    a, b = payloads(split.out), payloads(local.out)
    assert set(a) == set(b)
    for topic in a:
        assert a[topic] == b[topic], topic
    assert len(a["/piezoarm/piezo_voltages"]) == 2001
