"""Shared fixtures: paths, a ROS domain of its own per test, the run environment, rclpy contexts,
and helpers to start nodes and the ``piezoarm sim`` launcher.

Every ROS test gets its own ``ROS_DOMAIN_ID`` from :class:`piezoarm_ros.launch.DomainLease` (the
lock files that ``piezoarm sim`` uses too, so concurrent tests and runs never share a domain)
with ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``. Nothing here imports rclpy at import time:
the core tests do not need it.
"""
from __future__ import annotations

import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

REPO = Path(__file__).resolve().parents[1]
TESTBED = REPO / "config" / "testbed.yaml"
NODES_YAML = REPO / "config" / "nodes.yaml"


@pytest.fixture
def ros_domain(monkeypatch: pytest.MonkeyPatch) -> Iterator[int]:
    """A ROS domain id claimed for this test; this process's environment points at it."""
    from piezoarm_ros.launch import DomainLease

    with DomainLease() as lease:
        monkeypatch.setenv("ROS_DOMAIN_ID", str(lease.domain_id))
        monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
        monkeypatch.delenv("ROS_STATIC_PEERS", raising=False)
        yield lease.domain_id


@pytest.fixture
def ros_env(ros_domain: int) -> dict[str, str]:
    """The environment for child processes of this test (its domain, localhost discovery)."""
    from piezoarm_ros.launch import ros_env as make_env

    return make_env(ros_domain)


@pytest.fixture
def ros_context(ros_domain: int) -> Iterator[Any]:
    """An rclpy Context of this test alone, initialised on the test's domain."""
    import rclpy
    from rclpy.context import Context

    ctx = Context()
    rclpy.init(args=[], context=ctx, domain_id=ros_domain)
    try:
        yield ctx
    finally:
        rclpy.try_shutdown(context=ctx)


def node_args(node: str, **params: Any) -> list[str]:
    """``python -m piezoarm_ros.nodes.<node> --ros-args --params-file config/nodes.yaml -p ...``."""
    from piezoarm_ros.launch import node_command

    return node_command(node, params, params_file=NODES_YAML)


@pytest.fixture
def start_node(ros_env: dict[str, str]) -> Iterator[Any]:
    """``start_node(name, **params)`` starts one node as a process on the test's domain (a
    :class:`piezoarm_ros.launch.NodeProcess`, output kept in ``.tail``); every node still
    running at teardown is stopped."""
    from piezoarm_ros.launch import NodeProcess

    started: list[NodeProcess] = []

    def start(node: str, **params: Any) -> NodeProcess:
        proc = NodeProcess(node, node_args(node, **params), ros_env, None)
        started.append(proc)
        return proc

    yield start
    for proc in reversed(started):
        proc.stop()


@pytest.fixture
def piezoarm_cli(ros_env: dict[str, str]) -> Any:
    """``piezoarm_cli(*args, timeout=120)`` runs ``python -m piezoarm_ros.cli ARGS`` in the repo
    with the test's environment; a ``CompletedProcess`` with text output."""

    def run(*args: str, timeout: float = 120.0) -> subprocess.CompletedProcess[str]:
        return subprocess.run([sys.executable, "-m", "piezoarm_ros.cli", *args], cwd=REPO, env=ros_env,
                              capture_output=True, text=True, timeout=timeout, stdin=subprocess.DEVNULL)

    return run
