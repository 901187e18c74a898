"""CPU capability checks for the model's precision choices (bf16 needs AMX or AVX512-BF16 to be fast).

Callers use `bf16_supported()` to fall back to fp32 cleanly on other CPUs.
"""
from __future__ import annotations

import functools
import logging
from pathlib import Path

import torch

log = logging.getLogger(__name__)

BF16_FLAGS = ("amx_bf16", "avx512_bf16")


def cpu_flags() -> set[str]:
    """The CPU feature flags from /proc/cpuinfo (empty off Linux)."""
    try:
        text = Path("/proc/cpuinfo").read_text()
    except OSError:
        return set()
    for line in text.splitlines():
        if line.startswith("flags"):
            return set(line.split(":", 1)[1].split())
    return set()


@functools.lru_cache(maxsize=1)
def bf16_supported() -> bool:
    """True when this CPU has native bf16 matmul (AMX-BF16 or AVX512-BF16) and oneDNN can use it."""
    if not torch.backends.mkldnn.is_available():
        return False
    flags = cpu_flags()
    has_flag = any(f in flags for f in BF16_FLAGS)
    probe = getattr(torch.ops.mkldnn, "_is_mkldnn_bf16_supported", None)
    if probe is not None:
        try:
            return bool(probe()) and (has_flag or not flags)
        except RuntimeError:  # op missing in this build
            pass
    return has_flag
