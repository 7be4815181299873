"""The CPU kernels `import haco_bench` pins (haco_bench.kernels), checked in fresh processes."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from haco_bench import kernels
from tests.conftest import subprocess_env

_native = kernels.why_native()  # the opt-out alone does not skip: the probes clear it
pinnable = pytest.mark.skipif(
    _native is not None and not _native.startswith(kernels.OPT_OUT),
    reason=f"kernels stay native here: {_native}",
)

# A fresh process: import haco_bench first, then report what numpy, OpenBLAS and torch chose.
PROBE = r"""
import ctypes, glob, json, os, sys
import haco_bench
from haco_bench import kernels
import numpy, torch
libs = glob.glob(os.path.join(os.path.dirname(numpy.__file__), os.pardir, "numpy.libs", "*openblas*"))
core = None
for lib in libs:
    fn = getattr(ctypes.CDLL(lib), "scipy_openblas_get_corename64_", None)
    if fn is not None:
        fn.restype = ctypes.c_char_p
        core = fn().decode()
print(json.dumps({"state": kernels.state(), "openblas": core,
                  "torch": torch.backends.cpu.get_cpu_capability()}))
"""


def _probe(**env: str) -> dict:
    full = subprocess_env()
    for key in (*kernels.PINS, kernels.OPT_OUT):
        full.pop(key, None)
    full.update(env)
    out = subprocess.run(
        [sys.executable, "-c", PROBE], env=full, capture_output=True, text=True, timeout=120
    )
    assert out.returncode == 0, out.stderr[-2000:]
    return json.loads(out.stdout.strip().splitlines()[-1])


@pinnable
def test_import_pins_every_library_to_avx2_kernels() -> None:
    got = _probe()
    assert got["state"]["pinned"] and got["state"]["env"] == kernels.PINS
    assert got["state"]["late"] == []  # haco_bench came before numpy and torch
    assert got["torch"] == "AVX2"  # not AVX512 on a CPU that has it
    if got["openblas"] is not None:  # numpy's bundled OpenBLAS names its kernels
        assert got["openblas"] == "Haswell"


@pinnable
def test_a_value_the_user_set_wins_and_the_opt_out_keeps_native_kernels() -> None:
    got = _probe(OPENBLAS_CORETYPE="Sandybridge")
    assert got["state"]["env"]["OPENBLAS_CORETYPE"] == "Sandybridge"
    assert got["state"]["env"]["MKL_CBWR"] == kernels.PINS["MKL_CBWR"]
    if got["openblas"] is not None:
        assert got["openblas"] == "Sandybridge"
    native = _probe(HACO_NATIVE_KERNELS="1")
    assert (
        not native["state"]["pinned"] and "HACO_NATIVE_KERNELS" in native["state"]["native_reason"]
    )
    assert set(native["state"]["env"].values()) == {None}


def test_a_cpu_without_avx2_keeps_native_kernels(monkeypatch) -> None:
    monkeypatch.delenv(kernels.OPT_OUT, raising=False)
    monkeypatch.setattr(kernels.platform, "system", lambda: "Linux")
    monkeypatch.setattr(kernels.platform, "machine", lambda: "x86_64")
    monkeypatch.setattr(kernels, "cpu_flags", lambda: frozenset({"sse2", "avx", "fma"}))
    assert kernels.why_native() == "the CPU lacks avx2"
    for key in kernels.PINS:
        monkeypatch.delenv(key, raising=False)
    assert kernels.pin_kernels() == {}
    assert all(key not in kernels.os.environ for key in kernels.PINS)
    monkeypatch.setattr(kernels.platform, "machine", lambda: "aarch64")
    assert kernels.why_native().startswith("not Linux on x86-64")


def test_the_test_process_itself_is_pinned_before_numpy() -> None:
    """conftest imports haco_bench first, so in-process episodes here run the same
    kernels as the spawned workers they are compared with."""
    state = kernels.state()
    assert state["late"] == []
    if state["pinned"]:
        assert all(state["env"][k] is not None for k in kernels.PINS)


def test_describe_names_the_kernels_a_result_ran_on() -> None:
    assert kernels.describe(None) == "kernels not recorded"  # results made before the pins
    pinned = {"pinned": True, "native_reason": None, "cpu_flags": ["avx2", "fma", "avx512f"]}
    assert kernels.describe(pinned) == "pinned kernels (CPU: avx2 fma avx512f)"
    own = pinned | {"env": kernels.PINS | {"OPENBLAS_CORETYPE": "SkylakeX"}}
    assert kernels.describe(own) == (
        "pinned kernels, user-set OPENBLAS_CORETYPE=SkylakeX (CPU: avx2 fma avx512f)"
    )
    native = {"pinned": False, "native_reason": "HACO_NATIVE_KERNELS is set", "cpu_flags": []}
    assert kernels.describe(native) == "native kernels, HACO_NATIVE_KERNELS is set (CPU: no AVX2)"


def test_numpy_avx512_names_follow_the_installed_numpy(monkeypatch) -> None:
    """numpy 2.4 renamed its x86 dispatch targets; the other names only draw a warning."""
    monkeypatch.setattr(kernels.importlib.metadata, "version", lambda name: "2.4.6")
    assert kernels._numpy_avx512().split()[0] == "X86_V4"
    monkeypatch.setattr(kernels.importlib.metadata, "version", lambda name: "1.26.4")
    assert "AVX512_SKX" in kernels._numpy_avx512().split()


@pinnable
def test_the_installed_numpy_knows_every_name_it_is_asked_to_disable() -> None:
    env = subprocess_env()
    env.pop("NPY_DISABLE_CPU_FEATURES", None)
    env.pop(kernels.OPT_OUT, None)
    code = "import haco_bench, numpy, os; print(os.environ['NPY_DISABLE_CPU_FEATURES'])"
    out = subprocess.run(
        [sys.executable, "-W", "error::ImportWarning", "-c", code],
        env=env, capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert out.returncode == 0, out.stderr[-1500:]  # an unknown name is an ImportWarning
