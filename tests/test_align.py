"""Alignment against an independent float64 NumPy Kabsch/Umeyama, scipy and scikit-image."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import shapematch as sm
from reference import rotation, umeyama


def random_pair(rng, n=40, d=3, scale=1.0, noise=0.0):
    src = rng.standard_normal((n, d)) * 2 + rng.standard_normal(d) * 10
    r = rotation(d, rng)
    t = rng.standard_normal(d) * 5
    dst = scale * src @ r.T + t + noise * rng.standard_normal((n, d))
    return src, dst, r, t


@pytest.mark.parametrize("d", [2, 3])
@pytest.mark.parametrize("scale", [False, True])
def test_recovers_known_transform(d, scale):
    rng = np.random.default_rng(d)
    c = 1.7 if scale else 1.0
    src, dst, r, t = random_pair(rng, d=d, scale=c)
    fit = sm.align(src, dst, scale=scale)
    np.testing.assert_allclose(fit.rotation, r, atol=1e-12)
    np.testing.assert_allclose(fit.translation, t, atol=1e-10)
    assert fit.scale == pytest.approx(c, abs=1e-12)
    assert fit.rmsd < 1e-10
    assert fit.rank == d
    np.testing.assert_allclose(fit.apply(src), dst, atol=1e-10)
    back = fit.inverse()
    np.testing.assert_allclose(back.apply(dst), src, atol=1e-10)
    h = fit.matrix
    assert h.shape == (d + 1, d + 1)
    np.testing.assert_allclose((np.c_[src, np.ones(len(src))] @ h.T)[:, :d], dst, atol=1e-10)


@pytest.mark.parametrize("dtype,tol", [(np.float64, 1e-9), (np.float32, 1e-5)])
@pytest.mark.parametrize("d", [2, 3])
@pytest.mark.parametrize("scale", [False, True])
@pytest.mark.parametrize("weighted", [False, True])
def test_matches_numpy_umeyama(dtype, tol, d, scale, weighted):
    rng = np.random.default_rng(11 + d)
    for _ in range(20):
        src, dst, _, _ = random_pair(rng, n=30, d=d, scale=0.8, noise=0.3)
        src, dst = src.astype(dtype), dst.astype(dtype)
        w = rng.uniform(0, 2, 30).astype(dtype) if weighted else None
        r, t, c, e = umeyama(src, dst, w, scale=scale)
        fit = sm.align(src, dst, weights=w, scale=scale)
        assert fit.rotation.dtype == dtype
        np.testing.assert_allclose(fit.rotation, r, atol=tol)
        np.testing.assert_allclose(fit.translation, t, rtol=tol, atol=tol * 10)
        assert fit.scale == pytest.approx(c, rel=tol)
        assert fit.rmsd == pytest.approx(e, rel=tol)


def test_reflection():
    rng = np.random.default_rng(3)
    src = rng.standard_normal((25, 3))
    mirrored = src * [-1, 1, 1]
    rigid = sm.align(src, mirrored)
    assert np.linalg.det(rigid.rotation) == pytest.approx(1.0)
    free = sm.align(src, mirrored, reflection=True)
    assert np.linalg.det(free.rotation) == pytest.approx(-1.0)
    assert free.rmsd < 1e-12
    r, _, _, e = umeyama(src, mirrored)
    np.testing.assert_allclose(rigid.rotation, r, atol=1e-12)
    assert rigid.rmsd == pytest.approx(e)
    assert np.all(np.isnan(free.quaternion))


def test_degenerate_inputs():
    one = sm.align([[1.0, 2.0, 3.0]], [[0.0, 0.0, 0.0]], scale=True)
    assert (one.rank, one.scale) == (0, 1.0)
    np.testing.assert_array_equal(one.rotation, np.eye(3))
    np.testing.assert_array_equal(one.translation, [-1, -2, -3])
    two = sm.align([[0.0, 0, 0], [1, 0, 0]], [[0.0, 0, 0], [0, 0, 3]])
    assert two.rank == 1 and np.all(np.isfinite(two.rotation))
    np.testing.assert_allclose(two.rotation @ [1, 0, 0], [0, 0, 1], atol=1e-15)
    # The shortest such rotation: the y axis turns by 90 degrees and stays in the x-z plane.
    np.testing.assert_allclose(two.rotation @ [0, 1, 0], [0, 1, 0], atol=1e-15)
    line = np.c_[np.arange(5.0), 2 * np.arange(5.0), np.zeros(5)]
    assert sm.align(line, line + 1).rank == 1
    plane = np.random.default_rng(1).standard_normal((10, 3)) * [1, 1, 0]
    r = rotation(3, np.random.default_rng(2))
    fit = sm.align(plane, plane @ r.T)
    assert fit.rank == 2
    np.testing.assert_allclose(fit.rotation, r, atol=1e-12)
    same = np.ones((6, 3))
    fit = sm.align(same, same * 2, scale=True)
    assert fit.rank == 0 and np.all(np.isfinite(fit.rotation)) and fit.scale == 1
    coincident_target = sm.align(plane, np.zeros_like(plane), scale=True)
    assert coincident_target.rank == 0 and np.isfinite(coincident_target.rmsd)
    flat2d = sm.align([[0.0, 0.0], [1.0, 0.0]], [[0.0, 0.0], [0.0, 1.0]])
    assert flat2d.rank == 1
    np.testing.assert_allclose(flat2d.rotation, [[0, -1], [1, 0]], atol=1e-15)


def test_weights():
    rng = np.random.default_rng(4)
    src, dst, r, _ = random_pair(rng, n=20)
    dst[5] += 100  # outlier with zero weight
    w = np.ones(20)
    w[5] = 0
    np.testing.assert_allclose(sm.align(src, dst, weights=w).rotation, r, atol=1e-12)
    a = sm.align(src, dst, weights=np.full(20, 3.0))
    b = sm.align(src, dst)
    np.testing.assert_allclose(a.rotation, b.rotation, atol=1e-14)
    np.testing.assert_allclose(a.rmsd, b.rmsd, rtol=1e-13)


def test_identical_inputs_rmsd_exactly_zero():
    p = np.random.default_rng(5).standard_normal((214, 3))
    assert sm.rmsd(p, p) == 0.0
    assert sm.align(p, p).rmsd == 0.0
    assert sm.rmsd(p.astype(np.float32), p.astype(np.float32)) == 0.0


def test_rmsd_accuracy_bound():
    rng = np.random.default_rng(6)
    for dtype in (np.float32, np.float64):
        e = np.finfo(dtype).eps
        for _ in range(20):
            src, dst, _, _ = random_pair(rng, n=50, noise=1e-3)
            src, dst = src.astype(dtype), dst.astype(dtype)
            _, _, _, ref = umeyama(src, dst)
            rms = np.sqrt(((src - src.mean(0)) ** 2).sum(1).mean())
            assert abs(float(sm.rmsd(src, dst)) - ref) <= 100 * e * rms


def test_batches_broadcast():
    rng = np.random.default_rng(7)
    ref = rng.standard_normal((30, 3))
    rots = np.stack([rotation(3, rng) for _ in range(8)])
    frames = ref @ np.swapaxes(rots, -1, -2) + rng.standard_normal((8, 1, 3))
    fit = sm.align(ref, frames)
    assert fit.rotation.shape == (8, 3, 3) and fit.rmsd.shape == (8,)
    np.testing.assert_allclose(fit.rotation, rots, atol=1e-12)
    back = sm.align(frames, ref)  # the reverse broadcast
    np.testing.assert_allclose(back.rotation, np.swapaxes(rots, -1, -2), atol=1e-12)
    grid = sm.rmsd(frames.reshape(2, 4, 30, 3), ref, superpose=False)
    assert grid.shape == (2, 4)
    np.testing.assert_allclose(grid.ravel(), sm.rmsd(frames, ref, superpose=False))
    w = rng.uniform(0.5, 1, (2, 1, 30))
    out = sm.align(frames.reshape(2, 4, 30, 3), ref, weights=w)
    assert out.rotation.shape == (2, 4, 3, 3)
    q = sm.align(ref, frames).quaternion
    assert q.shape == (8, 4)
    np.testing.assert_allclose(np.linalg.norm(q, axis=-1), 1, atol=1e-12)


def test_agrees_with_scipy_align_vectors():
    rotation_cls = pytest.importorskip("scipy.spatial.transform").Rotation
    rng = np.random.default_rng(8)
    for _ in range(10):
        src, dst, _, _ = random_pair(rng, n=20, noise=0.2)
        a, b = dst - dst.mean(0), src - src.mean(0)
        rot, _ = rotation_cls.align_vectors(a, b)  # rotates b onto a
        fit = sm.align(src, dst)
        np.testing.assert_allclose(fit.rotation, rot.as_matrix(), atol=1e-10)
        qs = rot.as_quat()
        qs = qs if qs[3] >= 0 else -qs
        np.testing.assert_allclose(fit.quaternion, qs, atol=1e-10)


def test_agrees_with_skimage_similarity():
    transform = pytest.importorskip("skimage.transform")
    rng = np.random.default_rng(9)
    for _ in range(10):
        src, dst, _, _ = random_pair(rng, n=15, d=2, scale=1.3, noise=0.1)
        tf = (
            transform.SimilarityTransform.from_estimate(src, dst)
            if hasattr(transform.SimilarityTransform, "from_estimate")
            else _estimated(transform, src, dst)
        )
        fit = sm.align(src, dst, scale=True)
        np.testing.assert_allclose(fit.matrix, tf.params, atol=1e-10)


def _estimated(transform, src, dst):
    tf = transform.SimilarityTransform()
    assert tf.estimate(src, dst)
    return tf


def test_affine():
    rng = np.random.default_rng(10)
    src = rng.standard_normal((30, 3))
    m = rng.standard_normal((3, 3))
    dst = src @ m.T + [1, 2, 3]
    fit = sm.align_affine(src, dst)
    np.testing.assert_allclose(fit.linear, m, atol=1e-12)
    np.testing.assert_allclose(fit.translation, [1, 2, 3], atol=1e-12)
    assert fit.rank == 3 and fit.rmsd < 1e-12
    np.testing.assert_allclose(fit.apply(src), dst, atol=1e-12)
    noisy = dst + 0.1 * rng.standard_normal(dst.shape)
    ref, *_ = np.linalg.lstsq(np.c_[src, np.ones(30)], noisy, rcond=None)
    np.testing.assert_allclose(sm.align_affine(src, noisy).matrix[:3].T, ref, atol=1e-10)


@pytest.mark.parametrize(
    "kwargs, pattern",
    [
        (dict(source=np.zeros((3, 3)), target=np.zeros((4, 3))), "same number of points"),
        (dict(source=np.zeros((3, 4)), target=np.zeros((3, 4))), r"\(\.\.\., n, 2\)"),
        (dict(source=np.zeros((0, 3)), target=np.zeros((0, 3))), "no points"),
        (dict(source=[[0.0, 1.0], [np.nan, 1.0]], target=np.zeros((2, 2))), r"source\[1\]"),
        (dict(source=np.zeros((2, 2)), target=[[0.0, 1.0], [np.inf, 1.0]]), r"target\[1\]"),
        (dict(source=np.zeros((2, 2)), target=np.zeros((2, 2)), weights=[1.0, -1.0]), "negative"),
        (dict(source=np.zeros((2, 2)), target=np.zeros((2, 2)), weights=[0.0, 0.0]), "all zero"),
        (dict(source=np.zeros((2, 2)), target=np.zeros((2, 2)), weights=[1.0]), r"\(\.\.\., 2\)"),
        (dict(source=np.zeros((2, 4, 2)), target=np.zeros((3, 4, 2))), "do not broadcast"),
    ],
)
def test_errors(kwargs, pattern):
    for f in (sm.align, sm.rmsd, sm.align_affine):
        with pytest.raises(ValueError, match=pattern):
            f(**kwargs)


def test_error_names_batch_index():
    frames = np.zeros((4, 5, 3))
    frames[2, 3, 1] = np.nan
    with pytest.raises(ValueError, match=r"target\[2, 3\]"):
        sm.align(np.ones((5, 3)), frames)


@settings(max_examples=100, deadline=None)
@given(st.integers(1, 40), st.sampled_from([2, 3]), st.integers(0, 2**32 - 1), st.booleans())
def test_random_against_reference(n, d, seed, scale):
    rng = np.random.default_rng(seed)
    src, dst, _, _ = random_pair(rng, n=n, d=d, noise=0.5)
    fit = sm.align(src, dst, scale=scale)
    assert np.all(np.isfinite(fit.rotation)) and np.isfinite(fit.rmsd)
    assert np.linalg.det(fit.rotation) == pytest.approx(1.0)
    if n == 1:
        assert float(fit.rmsd) <= 1e-12 * np.abs(dst).max()
        return
    # Optimality: no worse than the reference's objective (which is unique when rank >= d-1).
    _, _, _, e = umeyama(src, dst, scale=scale)
    assert float(fit.rmsd) <= e * (1 + 1e-9) + 1e-12


def test_unaligned_buffers():
    # Arrays deserialised from network buffers (Dask workers) can be unaligned.
    ref = np.random.default_rng(12).standard_normal((50, 3))
    buf = bytearray(ref.nbytes + 1)
    unaligned = np.frombuffer(buf, dtype=np.float64, count=ref.size, offset=1).reshape(50, 3)
    unaligned[:] = ref
    assert not unaligned.flags.aligned
    assert sm.rmsd(unaligned, ref) == 0.0
    np.testing.assert_array_equal(sm.svd(unaligned[:3]).S, sm.svd(ref[:3]).S)
    # The single-pair fast path declines unaligned input; the general path gives the same.
    moved = ref @ sm.polar(ref[:3]).rotation.T + 2.0
    for a, b in ((unaligned, moved), (moved, unaligned)):
        fit, want = sm.align(a, b), sm.align(np.array(a), np.array(b))
        for got, expected in zip(fit, want):
            np.testing.assert_array_equal(got, expected)


@pytest.mark.parametrize("batch", [(), (4,)])
@pytest.mark.parametrize("weighted", [False, True])
def test_every_field_is_an_array_of_the_batch_shape(batch, weighted):
    """`scale`, `rmsd` and `rank` are arrays (0-d for one pair), never NumPy scalars, in
    every result: the fast single-pair path, the general one and `inverse()` alike."""
    rng = np.random.default_rng(5)
    src = rng.standard_normal((*batch, 10, 3))
    dst = rng.standard_normal((*batch, 10, 3))
    w = np.ones(10) if weighted else None
    fit = sm.align(src, dst, weights=w, scale=True)
    affine = sm.align_affine(src, dst, weights=w)
    for result in (fit, fit.inverse(), fit.inverse().inverse(), affine):
        for name in ("scale", "rmsd", "rank"):
            if hasattr(result, name):
                value = getattr(result, name)
                assert isinstance(value, np.ndarray) and value.shape == batch, (name, value)
    rmsd = sm.rmsd(src, dst, weights=w)
    assert isinstance(rmsd, np.ndarray) and rmsd.shape == batch
