"""What the machine has to give: the memory a new allocation can count on.

The solvers that refuse work they could not finish (the joint LP, the sound bounds) and the size
limits (:mod:`reach_ros.limits`) ask here, so that every estimate is compared with the same
number.
"""

from __future__ import annotations

import os

__all__ = ["available_memory"]


def available_memory() -> int | None:
    """Bytes of memory available to a new allocation (Linux ``MemAvailable``, else the
    physical memory).

    Returns
    -------
    int or None
        The bytes, or None where neither is known.
    """
    try:
        with open("/proc/meminfo") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    try:
        return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (ValueError, OSError, AttributeError):
        return None
