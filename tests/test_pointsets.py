"""Covariance, principal axes and anisotropic kernels against NumPy and their invariants."""

from __future__ import annotations

import numpy as np
import pytest

import shapematch as sm


def test_covariance_matches_numpy():
    rng = np.random.default_rng(0)
    p = rng.standard_normal((4, 50, 3)) @ rng.standard_normal((3, 3))
    w = rng.uniform(0, 1, (4, 50))
    c = sm.covariance(p, w)
    for k in range(4):
        np.testing.assert_allclose(c[k], np.cov(p[k].T, bias=True, aweights=w[k]), atol=1e-12)
    np.testing.assert_allclose(sm.covariance(p[0]), np.cov(p[0].T, bias=True), atol=1e-12)
    assert sm.covariance(p.astype(np.float32)).dtype == np.float32


def test_principal_axes_match_numpy_eigh():
    rng = np.random.default_rng(1)
    for d in (2, 3):
        p = rng.standard_normal((6, 200, d)) * np.arange(1, d + 1)[::-1] + 5
        fit = sm.principal_axes(p)
        assert fit.axes.shape == (6, d, d) and fit.variances.shape == (6, d)
        np.testing.assert_allclose(np.linalg.det(fit.axes), 1, atol=1e-12)
        assert np.all(np.diff(fit.variances, axis=-1) <= 0)
        for k in range(6):
            w, v = np.linalg.eigh(np.cov(p[k].T, bias=True))
            np.testing.assert_allclose(fit.variances[k], w[::-1], rtol=1e-12)
            # Same axes up to sign.
            np.testing.assert_allclose(
                np.abs(np.sum(fit.axes[k] * v[:, ::-1], axis=0)), 1, atol=1e-9
            )
            np.testing.assert_allclose(fit.centroid[k], p[k].mean(0), atol=1e-12)
    with pytest.raises(ValueError, match="weights"):
        sm.principal_axes(np.zeros((3, 2)), weights=[0.0, 0.0, 0.0])
    with pytest.raises(ValueError, match="shape"):
        sm.principal_axes(np.zeros((3, 4)))


def slab(spacing=0.1, n=12, layers=6):
    g = np.arange(n) * spacing
    z = -np.arange(layers) * spacing
    return np.stack(np.meshgrid(g, g, z, indexing="ij"), -1).reshape(-1, 3)


def test_anisotropic_kernels():
    rng = np.random.default_rng(2)
    x = slab() + 0.003 * rng.standard_normal((12 * 12 * 6, 3))
    isolated = np.array([[10.0, 10.0, 10.0]])
    pts = np.vstack([x, isolated])
    radius, k_r, k_n = 0.25, 4.0, 0.5
    res = sm.anisotropy(pts, radius, k_r=k_r, k_n=k_n, n_eps=25)
    g = res.kernels
    np.testing.assert_allclose(g, np.swapaxes(g, 1, 2), atol=1e-9 * np.abs(g).max())
    eig = np.linalg.eigvalsh(g)
    assert np.all(eig > 0)
    assert np.all(eig[:, -1] / eig[:, 0] <= k_r * (1 + 1e-9))
    # The isolated particle has only itself: the isotropic kernel I / (h k_n).
    np.testing.assert_allclose(g[-1], np.eye(3) / (radius / 2 * k_n))
    assert res.neighbors[-1] == 1
    # At the flat free surface (top layer, away from the edges) the kernel's shortest axis,
    # the eigenvector of G's largest eigenvalue, is the normal z.
    top = np.flatnonzero(
        (np.abs(x[:, 2]) < 0.01) & np.all((x[:, :2] > 0.35) & (x[:, :2] < 0.75), axis=1)
    )
    assert len(top) > 4
    for k in top:
        _, v = np.linalg.eigh(g[k])
        assert abs(v[2, -1]) > 0.95, v[:, -1]
    # Smoothed centres move toward the neighbourhood mean: inward (down) at the surface.
    assert np.all(res.centers[top, 2] < x[top, 2])


def test_anisotropy_errors():
    with pytest.raises(ValueError, match="shape"):
        sm.anisotropy(np.zeros((5, 4)), 0.1)
    with pytest.raises(ValueError, match="radius"):
        sm.anisotropy(np.zeros((5, 3)), -1.0)
    with pytest.raises(ValueError, match="NaN"):
        sm.anisotropy(np.full((5, 3), np.nan), 0.1)
