"""Shared fixtures: the device parameter, the CUDA compiler check, the HDRI folder, fixed seeds."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest
import warp as wp

from shprobe._arrays import resolve_device

REPO = Path(__file__).resolve().parent.parent
ASSETS = Path(__file__).resolve().parent / "assets"


def _cuda_available() -> bool:
    resolve_device("cpu")  # initialises Warp quietly
    return wp.get_cuda_device_count() > 0


DEVICES = [
    "cpu",
    pytest.param("cuda", marks=[pytest.mark.cuda, pytest.mark.skipif(not _cuda_available(), reason="no CUDA device")]),
]


@pytest.fixture(params=DEVICES)
def device(request) -> str:
    """Each test that takes ``device`` runs on the CPU and, where present, on CUDA."""
    return request.param


@pytest.fixture
def cuda_compiler() -> None:
    """Skips the test where Warp cannot build CUDA modules ahead of time (no GPU is needed)."""
    from _cuda_build import can_build_cuda

    if not can_build_cuda():
        pytest.skip("this Warp has no CUDA compiler or no ahead-of-time build")


def hdri_dir() -> Path | None:
    """``$SHPROBE_HDRI_DIR``, else ``../shared/hdri`` beside the checkout, else None."""
    for cand in (os.environ.get("SHPROBE_HDRI_DIR"), REPO.parent / "shared" / "hdri"):
        if cand and Path(cand).is_dir() and any(Path(cand).glob("*.exr")):
            return Path(cand)
    return None


@pytest.fixture
def hdri_path():
    """A function giving the path of a named HDRI, skipping the test when absent."""

    def get(name: str) -> Path:
        d = hdri_dir()
        if d is None or not (d / f"{name}.exr").exists():
            pytest.skip(f"HDRI {name}.exr not found (set SHPROBE_HDRI_DIR or put ../shared/hdri beside the checkout)")
        return d / f"{name}.exr"

    return get


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(12345)


def z_limit(comparisons: int, family_alpha: float = 1e-3) -> float:
    """|z| bound for ``comparisons`` independent z-scores at family-wise false-alarm rate
    ``family_alpha`` (Sidak): one 4-sigma check is right for a handful of values, not for
    hundreds of coefficients at once."""
    from scipy.stats import norm

    per_test = 1.0 - (1.0 - family_alpha) ** (1.0 / max(1, int(comparisons)))
    return max(4.0, float(norm.isf(per_test / 2.0)))
