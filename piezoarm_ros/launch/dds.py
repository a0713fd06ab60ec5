"""The DDS environment of a run: its domain, discovery on this machine only, and a Fast DDS
profile with a short participant lease and transports bound to loopback only (or to the one
interface a network run names: :mod:`piezoarm_ros.launch.network`).

A killed process is noticed by its DDS peers when its participant's lease expires: 20 s with
Fast DDS's defaults, during which a lockstep plant publishing to a killed recorder's KEEP_ALL
readers is blocked. The launcher's runs use a lease of :data:`PARTICIPANT_LEASE_S`, announced
every :data:`LEASE_ANNOUNCEMENT_S` (the defaults' ratio), through a Fast DDS XML profile
(:func:`fastdds_profile`) unless the environment names a profile of its own.
"""
from __future__ import annotations

import hashlib
import os
from pathlib import Path

from .lockdir import lock_dir, read_file, write_file
from .network import LOOPBACK, Network, peers_xml, transport_xml

PARTICIPANT_LEASE_S = 3.0
"""DDS participant lease of the launcher's runs (s): a killed node is noticed within this."""
LEASE_ANNOUNCEMENT_S = 0.5
"""How often each participant announces it is alive (s); the lease tolerates 5 missed ones."""
PROFILE_ENV = ("FASTRTPS_DEFAULT_PROFILES_FILE", "FASTDDS_DEFAULT_PROFILES_FILE")
"""The environment variables naming a Fast DDS XML profile (2.x, 3.x)."""


def _duration_xml(seconds: float) -> str:
    sec, nanosec = divmod(round(seconds * 1e9), 1_000_000_000)
    return f"<sec>{sec}</sec><nanosec>{nanosec}</nanosec>"


def profile_xml(network: Network = LOOPBACK) -> str:
    """The Fast DDS XML profile of a run: the short participant lease and the transports of
    ``network`` (:mod:`piezoarm_ros.launch.network`: loopback only unless told otherwise)."""
    descriptors, transports = transport_xml(network)
    return f"""<?xml version="1.0" encoding="UTF-8" ?>
<!-- written by piezoarm_ros.launch.dds: the participant lease and transports of piezoarm sim's runs -->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
{descriptors}  <participant profile_name="piezoarm_participant" is_default_profile="true">
    <rtps>
{transports}      <builtin>
        <discovery_config>
          <leaseDuration>{_duration_xml(PARTICIPANT_LEASE_S)}</leaseDuration>
          <leaseAnnouncement>{_duration_xml(LEASE_ANNOUNCEMENT_S)}</leaseAnnouncement>
        </discovery_config>
{peers_xml(network)}      </builtin>
    </rtps>
  </participant>
</profiles>
"""


FASTDDS_PROFILE = profile_xml()
"""The default profile: loopback only."""


def fastdds_profile(network: Network = LOOPBACK) -> Path:
    """The Fast DDS XML profile of the launcher's runs (:func:`profile_xml`), written in the
    per-user lock directory (:func:`~piezoarm_ros.launch.lockdir.lock_dir`): the default
    (loopback) profile as ``fastdds_profile.xml``, a network run's as one file per content
    (named by its hash, so that concurrent runs on other networks never replace it under a run);
    replaced atomically when it is not that regular file;
    :class:`~piezoarm_ros.errors.ConfigError` (one line) when something planted there cannot be
    replaced (a directory)."""
    text = profile_xml(network)
    name = ("fastdds_profile.xml" if network == LOOPBACK
            else f"fastdds_profile_{hashlib.sha256(text.encode()).hexdigest()[:12]}.xml")
    path = lock_dir() / name
    if read_file(path) != text:
        write_file(path, text)
    return path


def ros_env(domain_id: int, base: dict[str, str] | None = None, network: Network = LOOPBACK) -> dict[str, str]:
    """The environment of a run's processes: its domain, its discovery range (localhost only
    by default), the short participant lease and the transports (:func:`fastdds_profile`)
    unless a profile is named already (a network run always gets its own)."""
    env = dict(os.environ if base is None else base)
    own_profile = network != LOOPBACK or not any(env.get(name) for name in PROFILE_ENV)
    # a profile of the environment's own: discovery on localhost only, transports as rmw makes them
    env.update({"ROS_DOMAIN_ID": str(domain_id), "PYTHONUNBUFFERED": "1",
                "ROS_AUTOMATIC_DISCOVERY_RANGE": network.range if own_profile else "LOCALHOST"})
    env.pop("ROS_STATIC_PEERS", None)
    env.pop("ROS_LOCALHOST_ONLY", None)
    if own_profile:
        for name in PROFILE_ENV:
            env.pop(name, None)
        env[PROFILE_ENV[0]] = str(fastdds_profile(network))
    return env
