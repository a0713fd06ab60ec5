"""Where a run's DDS traffic may go: loopback only (the default), or one network interface.

Fast DDS's built-in transports bind UDP on every interface (``0.0.0.0``). With
``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``, rmw_fastrtps (Jazzy) replaces the participant's
transports by its own shared memory + UDPv4 without an interface list, which also binds
``0.0.0.0`` (checked with ``ss -ulpn``): LOCALHOST limits whom discovery talks to, not what
listens. The launcher's runs therefore use ``SYSTEM_DEFAULT`` (rmw leaves the XML profile's
transports alone) with a Fast DDS profile (:func:`transport_xml`, Fast DDS 2.14's XML) that
turns the built-in transports off (``useBuiltinTransports`` false), declares its own, and
discovers by unicast only (a unicast metatraffic locator and initial peers, no multicast
listener):

- default (:data:`LOOPBACK`): shared memory plus UDPv4 with ``interfaceWhiteList`` 127.0.0.1:
  nothing is bound to another address;
- :class:`Network` with ``interface`` (an IPv4 address of this host, or an interface name
  resolved to its address): UDPv4 on that address only, no shared memory (so that peers in
  other network namespaces of one host really use the network), and ``peers`` as the initial
  peers of discovery (unicast: no multicast is needed across the link). Plant and controller
  on two machines: each names its own address as ``interface`` and the other's as a peer, on
  the same ROS domain.

``discovery_range`` is ``ROS_AUTOMATIC_DISCOVERY_RANGE``; leave it ``SYSTEM_DEFAULT`` unless
the transports are meant to be rmw's (``LOCALHOST``, ``SUBNET`` give rmw's own, bound to every
interface).
"""
from __future__ import annotations

import ipaddress
import socket
import subprocess
from dataclasses import dataclass
from typing import Any

from ..errors import ConfigError
from ..safe_yaml import excerpt, load_yaml_text

RANGES = ("LOCALHOST", "SUBNET", "SYSTEM_DEFAULT", "OFF")
LOOPBACK_ADDRESS = "127.0.0.1"
MAX_PARTICIPANTS = 32
"""Participants per host and domain that unicast discovery finds (Fast DDS ``maxInitialPeersRange``)."""


@dataclass(frozen=True)
class Network:
    """The DDS transports of a run (see the module docstring)."""

    interface: str | None = None
    """IPv4 address (or interface name) DDS binds to; None: loopback only."""
    peers: tuple[str, ...] = ()
    """IPv4 addresses of the other hosts (initial peers of discovery)."""
    discovery_range: str | None = None
    """``ROS_AUTOMATIC_DISCOVERY_RANGE``; None: SYSTEM_DEFAULT (the profile's transports)."""

    def __post_init__(self) -> None:
        for peer in self.peers:
            _ipv4(peer, "--peers")
        if self.discovery_range is not None and self.discovery_range not in RANGES:
            raise ConfigError(f"--discovery-range: {self.discovery_range!r} is not allowed "
                              f"(allowed: {', '.join(RANGES)})")
        if self.interface is None and self.peers:
            raise ConfigError("--peers: needs --interface (the address of this host that DDS may use)")

    @property
    def address(self) -> str:
        """The IPv4 address DDS binds to."""
        return LOOPBACK_ADDRESS if self.interface is None else interface_address(self.interface)

    @property
    def range(self) -> str:
        return self.discovery_range or "SYSTEM_DEFAULT"


LOOPBACK = Network()


@dataclass(frozen=True)
class Placement:
    """Where the launcher starts one node: a command prefix (e.g. ``("ip", "netns", "exec", "a")``)
    and the node's network."""

    prefix: tuple[str, ...] = ()
    network: Network = LOOPBACK


def _ipv4(text: str, what: str) -> str:
    try:
        return str(ipaddress.IPv4Address(text))
    except ValueError:
        raise ConfigError(f"{what}: {text!r} is not an IPv4 address (allowed: e.g. 10.231.0.2)") from None


def interface_address(interface: str) -> str:
    """The IPv4 address of ``interface``: itself if it is one, else the first address of the
    interface of that name (``ip -4 -o addr show dev NAME``)."""
    try:
        return str(ipaddress.IPv4Address(interface))
    except ValueError:
        pass
    if interface not in {name for _, name in socket.if_nameindex()}:
        raise ConfigError(f"--interface: {interface!r} is neither an IPv4 address nor an interface of this host")
    out = subprocess.run(["ip", "-4", "-o", "addr", "show", "dev", interface], capture_output=True, text=True,
                         check=False).stdout.split()
    if "inet" not in out:
        raise ConfigError(f"--interface: {interface!r} has no IPv4 address")
    return out[out.index("inet") + 1].split("/")[0]


def transport_xml(network: Network) -> tuple[str, str]:
    """The ``<transport_descriptors>`` block and the participant's ``<rtps>`` transport lines
    (``userTransports``, ``useBuiltinTransports``) of ``network``."""
    udp = (f"    <transport_descriptor>\n      <transport_id>piezoarm_udp</transport_id>\n"
           f"      <type>UDPv4</type>\n      <interfaceWhiteList><address>{network.address}</address>"
           f"</interfaceWhiteList>\n      <maxInitialPeersRange>{MAX_PARTICIPANTS}</maxInitialPeersRange>\n"
           f"    </transport_descriptor>\n")
    ids = ["piezoarm_udp"]
    shm = ""
    if network.interface is None:
        shm = ("    <transport_descriptor>\n      <transport_id>piezoarm_shm</transport_id>\n"
               "      <type>SHM</type>\n    </transport_descriptor>\n")
        ids.insert(0, "piezoarm_shm")
    descriptors = f"  <transport_descriptors>\n{shm}{udp}  </transport_descriptors>\n"
    users = "".join(f"<transport_id>{i}</transport_id>" for i in ids)
    rtps = f"      <userTransports>{users}</userTransports>\n      <useBuiltinTransports>false</useBuiltinTransports>\n"
    return descriptors, rtps


def peers_xml(network: Network) -> str:
    """Unicast discovery of ``network``, inside ``<builtin>``: the metatraffic locator on its
    address (so no multicast listener is opened) and the initial peers (its own address, for
    the other participants of this host, then ``peers``)."""
    own = f"<locator><udpv4><address>{network.address}</address></udpv4></locator>"
    unicast = f"        <metatrafficUnicastLocatorList>{own}</metatrafficUnicastLocatorList>\n"
    peers = (network.address, *network.peers)
    locators = "".join(f"<locator><udpv4><address>{p}</address></udpv4></locator>" for p in peers)
    return unicast + f"        <initialPeersList>{locators}</initialPeersList>\n"


def peer_addresses(values: list[str]) -> tuple[str, ...]:
    """The addresses of ``--peers`` given as ``ADDR[,ADDR...]``, the option repeatable (one
    value each, so that it never takes the positionals after it), in the order given."""
    return tuple(peer.strip() for value in values for peer in value.split(",") if peer.strip())


PEERS_HELP = ("with --interface: the other hosts' IPv4 addresses, ADDR[,ADDR...] (repeatable; initial peers "
              "of discovery)")


def node_parameters(items: list[str]) -> dict[str, Any]:
    """``NAME:=VALUE`` items as ``ros2 run``'s ``-p`` reads them: each value a YAML scalar or a
    flow sequence of scalars (``true`` a bool, ``1`` an int, ``0.5`` a float, ``"1"`` or any
    other text a string), read with :func:`~piezoarm_ros.safe_yaml.load_yaml_text`; one-line
    :class:`ConfigError` for an item without ``:=`` or a value ROS cannot hold."""
    params: dict[str, Any] = {}
    for item in items:
        name, sep, text = item.partition(":=")
        if not sep or not name:
            raise ConfigError(f"parameter {excerpt(item)} is not allowed (allowed: NAME:=VALUE)")
        try:
            value = load_yaml_text(text, max_depth=2)
        except ConfigError as exc:
            raise ConfigError(f"parameter {name}: {exc} (allowed: a YAML scalar or flow sequence)") from None
        scalars = value if isinstance(value, list) else [value]
        if not all(isinstance(v, (bool, int, float, str)) for v in scalars) or (isinstance(value, list) and not value):
            raise ConfigError(f"parameter {name}: {excerpt(text)} is not allowed (allowed: a bool, int, float or "
                              f"string, or a non-empty [list] of them; quote text that YAML reads otherwise)")
        params[name] = value
    return params


def main(argv: list[str] | None = None) -> int:
    """``python -m piezoarm_ros.launch.network --domain-id D --interface ADDR [--peers ADDR[,ADDR...]]
    NODE [NAME:=VALUE ...]``: run one node with a network run's DDS environment (the other host of
    a two-machine run, e.g. the controller beside ``piezoarm sim --remote-controller``). Each
    ``NAME:=VALUE`` is a node parameter, its value read as YAML (:func:`node_parameters`)."""
    import argparse
    import os
    import sys

    from .dds import ros_env
    from .process import node_command, nodes_params_file

    p = argparse.ArgumentParser(prog="python -m piezoarm_ros.launch.network", description=main.__doc__)
    p.add_argument("--domain-id", type=int, required=True, help="the run's ROS domain (as given to piezoarm sim)")
    p.add_argument("--interface", required=True, metavar="ADDR|NAME")
    p.add_argument("--peers", action="append", default=[], metavar="ADDR[,ADDR...]", help=PEERS_HELP)
    p.add_argument("--discovery-range", choices=RANGES)
    p.add_argument("node", choices=("plant", "controller", "recorder"))
    p.add_argument("params", nargs="*", metavar="NAME:=VALUE")
    args = p.parse_args(argv)
    try:
        params = node_parameters(args.params)
        env = ros_env(args.domain_id, network=Network(args.interface, peer_addresses(args.peers),
                                                      args.discovery_range))
    except ConfigError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    cmd = node_command(args.node, params, params_file=nodes_params_file())
    os.execvpe(cmd[0], cmd, env)
    return 0  # pragma: no cover


if __name__ == "__main__":
    raise SystemExit(main())
