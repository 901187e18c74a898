"""Choose OpenMP's wait policy before torch starts its thread pool.

Measured on the 2-core dev VM (docs/model.md): idle, spinning waiters give bf16 25-31 ms per frame and sleeping
ones 44-48 ms; oversubscribed (load above the core count), spinning makes torch 5-10x slower than sleeping.
"""
from __future__ import annotations

import logging
import os
import sys

log = logging.getLogger(__name__)


def configure_omp_wait_policy() -> str:
    """Set OMP_WAIT_POLICY=PASSIVE when the machine is busier than its cores, else leave OpenMP's default.

    The user's own OMP_WAIT_POLICY always wins. Only effective before torch is first imported in this process
    (child processes inherit it). Returns the policy in force ("default" when unset).
    """
    if "OMP_WAIT_POLICY" in os.environ:
        return os.environ["OMP_WAIT_POLICY"]
    if "torch" in sys.modules:
        log.debug("torch already imported: the OpenMP wait policy can no longer change in this process")
        return "default"
    try:
        load_1min = os.getloadavg()[0]
    except OSError:
        return "default"
    if load_1min > (os.cpu_count() or 1):
        os.environ["OMP_WAIT_POLICY"] = "PASSIVE"
        log.info("load average %.1f exceeds %d cores: OpenMP threads will sleep, not spin", load_1min,
                 os.cpu_count() or 1)
        return "PASSIVE"
    return "default"
