"""A ROS_DOMAIN_ID of one's own on this machine, so that two runs never see each other's
topics: a lock file per domain (/tmp/cbc_ros_domain_<id>.lock), held for as long as the
claiming process keeps the returned file open.  ROS-free; used by the test suite
(conftest.py) and by `cbc bench teardown`."""

from __future__ import annotations

import fcntl
import tempfile
from pathlib import Path
from typing import IO

DOMAIN_RANGE = range(30, 230)     # Fast DDS's port formula allows domain ids up to 232


def claim_free_domain(domains: range = DOMAIN_RANGE) -> tuple[int, IO]:
    """Lock the first free domain of `domains`; return it and the lock's open file (keep it
    open: closing it frees the domain).  Raises RuntimeError when every one is taken."""
    for domain in domains:
        fh = open(Path(tempfile.gettempdir()) / f"cbc_ros_domain_{domain}.lock", "w")
        try:
            fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            fh.close()
            continue
        return domain, fh
    raise RuntimeError(f"no free ROS_DOMAIN_ID in {domains.start}..{domains.stop - 1}")
