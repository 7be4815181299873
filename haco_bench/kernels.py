"""One set of CPU kernels on every x86-64 CPU with AVX2 and FMA, so seeded rows travel.

The numeric libraries under an episode choose their kernels for the CPU they find, and
different kernels round differently; one rounding bit changes a contact-rich rollout, so
the same seeds, weights and command gave other episodes on two CPU vendors
(docs/reproducibility.md has the measurements). Each variable in ``PINS`` names the
kernels of one library (numpy's OpenBLAS, torch's ATen, MKL and oneDNN, Mesa's llvmpipe
for the cameras). MuJoCo's own library has no CPU dispatch (it is built for AVX, with no
AVX-512 code), nor has daqp.

``pin_kernels()`` runs at ``import haco_bench`` and sets each variable the user has not
set, to the AVX2 level every such CPU has (llvmpipe to SSE4.1 at 128-bit vectors, the
setting other projects use to make its images agree across CPUs), unless ``HACO_NATIVE_KERNELS=1``,
the CPU lacks AVX2 or FMA, or the machine is not Linux on x86-64. numpy and OpenBLAS read
their variables when numpy is imported, so the pins take in a process only if
haco_bench is imported first: the ``haco-bench`` command and its worker processes always
are; ``state()["late"]`` names what was loaded before (result files keep ``state()``).
"""

from __future__ import annotations

import importlib.metadata
import os
import platform
import sys
from pathlib import Path
from typing import Any


def _numpy_avx512() -> str:
    """numpy's names for its AVX-512 targets, read from its metadata (numpy must not be
    imported yet): 2.4 groups x86 targets by level (X86_V4, …), earlier releases name
    each feature; a name the installed numpy does not dispatch only draws an
    ImportWarning."""
    try:
        version = importlib.metadata.version("numpy")
        newer = tuple(int(x) for x in version.split(".")[:2]) >= (2, 4)
    except (importlib.metadata.PackageNotFoundError, ValueError):
        newer = True
    if newer:
        return "X86_V4 AVX512_ICL AVX512_SPR"
    return "AVX512F AVX512CD AVX512_SKX AVX512_CLX AVX512_CNL AVX512_ICL AVX512_SPR"


PINS: dict[str, str] = {
    # numpy's OpenBLAS (the expert's IK and QP linear algebra): Haswell's AVX2 kernels,
    # not SkylakeX's AVX-512 ones
    "OPENBLAS_CORETYPE": "Haswell",
    # numpy's own loops: no AVX-512 variants
    "NPY_DISABLE_CPU_FEATURES": _numpy_avx512(),
    # torch: MKL's GEMMs on their AVX2 branch (conditional numerical reproducibility),
    # ATen's vectorised kernels, oneDNN's convolutions
    "MKL_CBWR": "AVX2,STRICT",
    "ATEN_CPU_CAPABILITY": "avx2",
    "ONEDNN_MAX_CPU_ISA": "AVX2",
    # Mesa llvmpipe's shader compiler (camera images)
    "GALLIUM_OVERRIDE_CPU_CAPS": "sse4.1",
    "LP_NATIVE_VECTOR_WIDTH": "128",
}
REQUIRED_FLAGS = ("avx2", "fma")
OPT_OUT = "HACO_NATIVE_KERNELS"
# CPU features that decide which kernels the libraries would pick unpinned
REPORTED_FLAGS = ("avx2", "fma", "avx512f", "avx512bw", "avx512vl", "avx512_vnni", "amx_tile")
WATCHED_MODULES = ("numpy", "torch")  # read some of their variables when imported

_late: list[str] = []


def cpu_flags() -> frozenset[str]:
    """The CPU's feature flags from /proc/cpuinfo (empty where it cannot be read)."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("flags"):
                return frozenset(line.split(":", 1)[1].split())
    except OSError:
        pass
    return frozenset()


def why_native() -> str | None:
    """Why this process keeps each library's own kernel choice, or None when it pins them."""
    if os.environ.get(OPT_OUT, "") not in ("", "0"):
        return f"{OPT_OUT} is set"
    if platform.system() != "Linux" or platform.machine() not in ("x86_64", "AMD64"):
        return f"not Linux on x86-64 ({platform.system()} {platform.machine()})"
    missing = [f for f in REQUIRED_FLAGS if f not in cpu_flags()]
    if missing:
        return f"the CPU lacks {', '.join(missing)}"
    return None


def pin_kernels() -> dict[str, str]:
    """Set every variable of ``PINS`` the user has not set (see the module docstring);
    returns the values in effect, empty when the kernels stay native."""
    if why_native() is not None:
        return {}
    _late[:] = [m for m in WATCHED_MODULES if m in sys.modules]
    for key, value in PINS.items():
        os.environ.setdefault(key, value)
    return {key: os.environ[key] for key in PINS}


def state() -> dict[str, Any]:
    """For provenance: pinned or not (and why not), the variables' values in effect, the
    modules loaded before the pins were set, and the CPU's deciding feature flags."""
    reason = why_native()
    flags = cpu_flags()
    return {
        "pinned": reason is None,
        "native_reason": reason,
        "env": {key: os.environ.get(key) for key in PINS},
        "late": list(_late),
        "cpu_flags": [f for f in REPORTED_FLAGS if f in flags],
    }


def describe(recorded: dict[str, Any] | None) -> str:
    """A result's ``provenance["kernels"]`` in words (for tables and comparisons)."""
    if not recorded:
        return "kernels not recorded"
    flags = " ".join(recorded.get("cpu_flags") or []) or "no AVX2"
    if recorded.get("pinned"):
        env = recorded.get("env") or {}
        own = [f"{k}={v}" for k, v in env.items() if k in PINS and v != PINS[k]]
        return f"pinned kernels{', user-set ' + ' '.join(own) if own else ''} (CPU: {flags})"
    return f"native kernels, {recorded.get('native_reason')} (CPU: {flags})"
