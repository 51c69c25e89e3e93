"""What made a recording or a figure: package versions, the scenario's digest, the platform's numerics.

A replay on another machine may differ in the last bits where a library
picks its code by CPU (OpenBLAS's kernel, glibc's FMA variants of libm,
numba compiling for the host CPU); :func:`numerics` is the part of the
platform that can change a float, and two platforms with the same
numerics must replay byte for byte.
"""

from __future__ import annotations

import hashlib
import os
import platform
import subprocess
from importlib import metadata
from pathlib import Path

import msgspec

PACKAGES = ("uav-aca", "numpy", "msgspec", "mcap", "eclipse-zenoh", "numba", "llvmlite")
NUMERIC_ENV = ("OPENBLAS_CORETYPE", "NUMBA_CPU_NAME", "NUMBA_CPU_FEATURES", "NUMBA_OPT", "NPY_DISABLE_CPU_FEATURES")
"""Environment variables that change which code computes a float."""
ULP_BOUND = 64
"""Largest float difference between two platforms' replays that is still the same result, in ulps of the
larger magnitude, at least of 1.0 (:func:`services.replay.ulps`)."""
_REPO = Path(__file__).resolve().parents[1]


def package_versions() -> dict[str, str]:
    """Installed version of every package a recording depends on ("not installed" if absent)."""
    out = {}
    for name in PACKAGES:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = _checkout_version() if name == "uav-aca" else "not installed"
    return out


def _checkout_version() -> str:
    """uav-aca run from a checkout without being installed: the pyproject's version."""
    import tomllib

    try:
        with open(_REPO / "pyproject.toml", "rb") as f:
            return f"{tomllib.load(f)['project']['version']} (checkout, not installed)"
    except (OSError, KeyError, tomllib.TOMLDecodeError):
        return "not installed"


def commit() -> str:
    """The git commit of the running code ("+dirty" with uncommitted changes), or "unknown" outside a checkout."""
    try:
        head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=_REPO, capture_output=True, text=True, timeout=5)
        if head.returncode != 0:
            return "unknown"
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=_REPO,
                               capture_output=True, text=True, timeout=5).stdout.strip()
        return head.stdout.strip() + ("+dirty" if dirty else "")
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def scenario_digest(scenario) -> str:
    """The first 12 hex digits of the SHA-256 of the scenario as the services see it (its JSON)."""
    return hashlib.sha256(msgspec.json.encode(scenario)).hexdigest()[:12]


def _cpuinfo() -> dict[str, str]:
    out: dict[str, str] = {}
    try:
        with open("/proc/cpuinfo", encoding="utf-8", errors="replace") as f:
            for line in f:
                name, sep, value = line.partition(":")
                if not sep:
                    break  # the end of the first processor's block
                out.setdefault(name.strip(), value.strip())
    except OSError:
        pass
    return out


def cpu_model() -> str:
    return _cpuinfo().get("model name") or platform.processor() or platform.machine()


def blas() -> str:
    """numpy's BLAS and the kernel it runs here (threadpoolctl reads it from the loaded library)."""
    from threadpoolctl import threadpool_info

    for lib in threadpool_info():
        if lib.get("user_api") == "blas":
            return f"{lib.get('internal_api')} {lib.get('version')} {lib.get('architecture')}"
    return "none found"


def numerics() -> dict[str, str]:
    """Everything on this platform that can change the last bit of a float the services compute."""
    import llvmlite.binding as llvm
    import numpy as np

    info = _cpuinfo()
    facts = {
        "cpu.model": cpu_model(),
        "cpu.flags": " ".join(sorted((info.get("flags") or info.get("Features") or "").split())),
        "machine": platform.machine(),
        "libc": " ".join(platform.libc_ver()),
        "python": platform.python_version(),
        "numpy": np.__version__,
        "numpy.simd": " ".join(sorted(k for k, v in _numpy_cpu_features().items() if v)),
        "blas": blas(),
        "numba": package_versions()["numba"],
        "llvm.cpu": os.environ.get("NUMBA_CPU_NAME") or llvm.get_host_cpu_name(),
    }
    facts.update({f"env.{name}": os.environ.get(name, "") for name in NUMERIC_ENV})
    return facts


def _numpy_cpu_features() -> dict[str, bool]:
    try:
        from numpy._core._multiarray_umath import __cpu_features__
    except ImportError:  # numpy 1.x
        from numpy.core._multiarray_umath import __cpu_features__
    return __cpu_features__


def platform_facts() -> dict[str, str]:
    """The platform record of a recording: :func:`numerics`, the OS, the package versions and the commit."""
    return {**numerics(), "os": platform.platform(),
            **{f"version.{name}": v for name, v in package_versions().items()}, "commit": commit()}


def numerics_differ(recorded: dict[str, str], here: dict[str, str] | None = None) -> list[str]:
    """The :func:`numerics` keys whose values differ from ``recorded`` (a platform record; {} differs in all)."""
    here = numerics() if here is None else here
    if not recorded:
        return ["no platform record in the recording"]
    return [k for k, v in here.items() if recorded.get(k) != v]
