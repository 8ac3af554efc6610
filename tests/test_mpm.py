"""The MPM snow example: plasticity clamp, reconstruction, agreement with numpy.linalg.svd,
mass conservation."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import numpy as np
import pytest

import shapematch as sm

spec = importlib.util.spec_from_file_location(
    "mpm_snow", Path(__file__).resolve().parent.parent / "examples" / "mpm_snow.py"
)
mpm = importlib.util.module_from_spec(spec)
sys.modules["mpm_snow"] = mpm  # dataclasses look their module up
spec.loader.exec_module(mpm)


@pytest.fixture(scope="module")
def runs():
    # Thrown from next to the wall, so that it hits it within the run.
    a, _ = mpm.run(300, mpm.svd_shapematch, particles=400, start=(0.75, 0.5))
    b, _ = mpm.run(300, mpm.svd_numpy, particles=400, start=(0.75, 0.5))
    return a, b


def test_clamped_singular_values_stay_in_range(runs):
    snow, _ = runs
    s = np.linalg.svd(snow.F, compute_uv=False)
    assert np.all(s >= 1 - mpm.THETA_C - 1e-9) and np.all(s <= 1 + mpm.THETA_S + 1e-9)
    assert np.any(np.abs(snow.Jp - 1) > 1e-6)  # plastic flow happened


def test_deformation_gradients_reconstruct(runs):
    snow, _ = runs
    u, s, vh = sm.svd(snow.F, rotations=True)
    np.testing.assert_allclose(u @ (s[:, :, None] * vh), snow.F, atol=1e-13)
    assert np.allclose(np.linalg.det(u), 1) and np.allclose(np.linalg.det(vh), 1)


def test_matches_numpy_svd_run(runs):
    # Only U clamp(Σ) Vᵀ and U Vᵀ enter the step; they are unique even where σ repeat
    # (F = I at the start), so the two runs agree although U and V need not.
    a, b = runs
    np.testing.assert_allclose(a.x, b.x, rtol=0, atol=1e-5)
    np.testing.assert_allclose(a.F, b.F, rtol=0, atol=1e-5)
    np.testing.assert_allclose(a.Jp, b.Jp, rtol=0, atol=1e-5)


def test_grid_transfer_conserves_mass(runs):
    snow, _ = runs
    assert snow.grid_mass.sum() == pytest.approx(len(snow.x) * snow.p_mass, rel=1e-12)
