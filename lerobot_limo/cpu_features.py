"""Whether this CPU computes bfloat16 natively, and what ``--policy.use_amp=true`` should do on it.

bf16 autocast pays on a CPU only where the hardware has bf16 dot products: AMX (``amx_bf16``) or
AVX-512 BF16 (``avx512_bf16``) on x86, the BF16 extension (``bf16``) on Arm. Elsewhere PyTorch emulates
bf16 and a LiMo step gets slower than fp32 (2.2x at inference on a 2-core Xeon without AMX), so use_amp
falls back to fp32 there, with one warning that names the missing CPU flags. ``avx512_bf16`` without AMX
(an AMD EPYC) is enough for the paper's network: bf16 inference 1.8x and training 1.75x faster than fp32;
the demo's small network gains nothing there (its matmuls are too small: training 1.2x slower), which is
why limo-demo and benchmarks/paper_effect.py train it in fp32 (benchmarks/RESULTS.md, "Inference" and
"Training throughput").

``LIMO_CPU_BF16`` overrides the detection: ``auto`` (the default), ``force`` (bf16 even where emulated:
benchmarks and tests of the bf16 path), ``off`` (never bf16 on the CPU).
"""

from __future__ import annotations

import functools
import logging
import os
import platform

logger = logging.getLogger(__name__)

X86_BF16_FLAGS = ("amx_bf16", "avx512_bf16")  # either one gives hardware bf16 dot products
ARM_BF16_FLAGS = ("bf16",)
OVERRIDE_ENV = "LIMO_CPU_BF16"
OVERRIDE_CHOICES = ("auto", "force", "off")

_warned: set[str] = set()


@functools.cache
def cpu_flags() -> frozenset[str]:
    """The CPU's feature flags from /proc/cpuinfo (x86 ``flags``, Arm ``Features``); empty where unknown."""
    try:
        with open("/proc/cpuinfo", encoding="utf-8", errors="replace") as handle:
            for line in handle:
                key, _, value = line.partition(":")
                if key.strip() in ("flags", "Features"):
                    return frozenset(value.split())
    except OSError:
        pass
    return frozenset()


def bf16_flags_wanted() -> tuple[str, ...]:
    """The flags that would make bf16 native on this kind of CPU."""
    return ARM_BF16_FLAGS if platform.machine().lower() in ("aarch64", "arm64") else X86_BF16_FLAGS


def has_native_bf16(flags: frozenset[str] | None = None) -> bool:
    """True where the CPU has one of the flags of ``bf16_flags_wanted()``."""
    flags = cpu_flags() if flags is None else flags
    return any(flag in flags for flag in bf16_flags_wanted())


def cpu_bf16_description() -> str:
    """For benchmark reports: which bf16 flags this CPU has, e.g. ``native (amx_bf16)`` or ``none
    (no amx_bf16 / avx512_bf16: emulated)``."""
    wanted = bf16_flags_wanted()
    present = [flag for flag in wanted if flag in cpu_flags()]
    if present:
        return f"native ({', '.join(present)})"
    return f"none (no {' / '.join(wanted)}: emulated)"


def _override() -> str:
    value = os.environ.get(OVERRIDE_ENV, "auto").strip().lower() or "auto"
    if value not in OVERRIDE_CHOICES:
        raise ValueError(f"{OVERRIDE_ENV}={value!r} is not valid; expected one of {OVERRIDE_CHOICES}")
    return value


def cpu_bf16_allowed(context: str = "use_amp") -> bool:
    """Whether bf16 autocast should run on this CPU; warns once per process (per context) when not.

    Args:
        context: what asked (``use_amp`` at inference, ``use_amp`` in training, ...), named in the warning.
    """
    override = _override()
    if override == "force":
        return True
    if override == "off":
        return False
    if has_native_bf16():
        return True
    if context not in _warned:
        _warned.add(context)
        wanted = " or ".join(bf16_flags_wanted())
        logger.warning(
            "%s: this CPU has no native bfloat16 (no %s in /proc/cpuinfo), so bf16 would be emulated and "
            "slower than float32; running in float32 instead (set %s=force to use bf16 anyway)",
            context,
            wanted,
            OVERRIDE_ENV,
        )
    return False
