"""The DDS environment of a run: its domain, discovery on this machine only, and a Fast DDS
profile with a short participant lease.

A killed process is noticed by its DDS peers when its participant's lease expires: 20 s with
Fast DDS's defaults, during which a lockstep plant publishing to a killed recorder's KEEP_ALL
readers is blocked. The launcher's runs use a lease of :data:`PARTICIPANT_LEASE_S`, announced
every :data:`LEASE_ANNOUNCEMENT_S` (the defaults' ratio), through a Fast DDS XML profile
(:func:`fastdds_profile`) unless the environment names a profile of its own.
"""
from __future__ import annotations

import os
from pathlib import Path

from .lockdir import lock_dir, read_file, write_file

PARTICIPANT_LEASE_S = 3.0
"""DDS participant lease of the launcher's runs (s): a killed node is noticed within this."""
LEASE_ANNOUNCEMENT_S = 0.5
"""How often each participant announces it is alive (s); the lease tolerates 5 missed ones."""
PROFILE_ENV = ("FASTRTPS_DEFAULT_PROFILES_FILE", "FASTDDS_DEFAULT_PROFILES_FILE")
"""The environment variables naming a Fast DDS XML profile (2.x, 3.x)."""


def _duration_xml(seconds: float) -> str:
    sec, nanosec = divmod(round(seconds * 1e9), 1_000_000_000)
    return f"<sec>{sec}</sec><nanosec>{nanosec}</nanosec>"


FASTDDS_PROFILE = f"""<?xml version="1.0" encoding="UTF-8" ?>
<!-- written by piezoarm_ros.launch.dds: the participant lease of piezoarm sim's runs -->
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
    in the per-user lock directory (:func:`~piezoarm_ros.launch.lockdir.lock_dir`), replaced
    atomically when it is not that regular file; :class:`~piezoarm_ros.errors.ConfigError` (one
    line) when something planted there cannot be replaced (a directory)."""
    path = lock_dir() / "fastdds_profile.xml"
    if read_file(path) != FASTDDS_PROFILE:
        write_file(path, FASTDDS_PROFILE)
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
