"""An exclusive claim on a ROS domain id among the runs of this machine (``flock``), so that
concurrent ``piezoarm sim`` runs and test sessions never share a domain."""
from __future__ import annotations

import fcntl
import os
import tempfile
from pathlib import Path
from typing import IO

from ..errors import ConfigError

DOMAIN_IDS = range(10, 102)  # 0-101 are the safe ROS domain ids on Linux; leave 0-9 to others
LOCK_DIR = Path(tempfile.gettempdir()) / "piezoarm_ros-domains"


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
