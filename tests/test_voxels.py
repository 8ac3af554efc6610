"""`shapematch.downsample` against a float64 NumPy reference (``np.unique`` on the cells,
then means), in both dtypes and dimensions, far from the origin, for any thread count, and
its refusals."""

from __future__ import annotations

import numpy as np
import pytest

import shapematch as sm


def reference(p: np.ndarray, voxel: float, origin=None) -> np.ndarray:
    """The cells' means in float64, in the order of the cells' first points."""
    x = p.astype(np.float64)
    o = x.min(axis=0) if origin is None else np.asarray(origin, np.float64)
    cells = np.floor((x - o) / voxel)
    _, first, inverse, counts = np.unique(
        cells, axis=0, return_index=True, return_inverse=True, return_counts=True
    )
    inverse = inverse.reshape(-1)
    # Offsets from each cell's first point, then means: the reference keeps its digits
    # far from the origin too.
    base = x[first][inverse]
    sums = np.zeros((len(first), x.shape[1]))
    np.add.at(sums, inverse, x - base)
    means = x[first] + sums / counts[:, None]
    return means[np.argsort(first, kind="stable")]


def cloud(n: int, d: int, seed: int = 0, offset: float = 0.0) -> np.ndarray:
    return offset + np.random.default_rng(seed).random((n, d))


@pytest.mark.parametrize("d", [2, 3])
@pytest.mark.parametrize("voxel", [0.01, 0.1, 0.37, 2.0])
def test_centroids_against_the_numpy_reference(d, voxel):
    p = cloud(20_000, d, seed=d)
    got = sm.downsample(p, voxel)
    want = reference(p, voxel)
    assert got.dtype == np.float64 and got.shape == want.shape
    np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-15)


@pytest.mark.parametrize("offset", [1e3, 1e6, -1e9])
def test_far_from_the_origin(offset):
    p = cloud(5_000, 3, seed=1, offset=offset)
    got = sm.downsample(p, 0.05)
    np.testing.assert_allclose(got, reference(p, 0.05), rtol=1e-12, atol=0)


def test_float32_points_give_float32_centroids_of_their_exact_values():
    p = cloud(10_000, 3, seed=2).astype(np.float32)
    got = sm.downsample(p, 0.1)
    assert got.dtype == np.float32
    np.testing.assert_array_equal(got, reference(p, 0.1).astype(np.float32))


def test_an_origin_moves_the_grid():
    p = np.array([[0.1, 0.1], [0.9, 0.1], [1.1, 0.1]])
    # Anchored at the minimum (0.1): cells [0.1, 1.1) and [1.1, 2.1).
    np.testing.assert_allclose(sm.downsample(p, 1.0), [[0.5, 0.1], [1.1, 0.1]])
    # Anchored at 0: cells [0, 1) and [1, 2).
    np.testing.assert_allclose(sm.downsample(p, 1.0, origin=[0.0, 0.0]), [[0.5, 0.1], [1.1, 0.1]])
    # Anchored at 0.5: cells [-0.5, 0.5), [0.5, 1.5).
    np.testing.assert_allclose(sm.downsample(p, 1.0, origin=(0.5, 0.0)), [[0.1, 0.1], [1.0, 0.1]])
    np.testing.assert_allclose(
        sm.downsample(p, 1.0, origin=(0.5, 0.0)), reference(p, 1.0, (0.5, 0.0))
    )


def test_cells_come_in_the_order_of_their_first_points():
    p = np.array([[5.5, 0.0], [0.1, 0.0], [5.7, 0.0], [-3.2, 0.0], [0.3, 0.0]])
    got = sm.downsample(p, 1.0, origin=(-4.0, 0.0))
    np.testing.assert_allclose(got[:, 0], [5.6, 0.2, -3.2])


def test_the_same_bits_for_any_number_of_threads():
    p = cloud(200_000, 3, seed=3)
    before = sm.num_threads()
    try:
        sm.set_num_threads(1)
        one = sm.downsample(p, 0.02)
        sm.set_num_threads(2)
        two = sm.downsample(p, 0.02)
    finally:
        sm.set_num_threads(before)
    assert one.tobytes() == two.tobytes()


def test_no_points_give_no_cells():
    assert sm.downsample(np.zeros((0, 3)), 1.0).shape == (0, 3)


@pytest.mark.parametrize("voxel", [0.0, -1.0, float("nan"), float("inf")])
def test_a_voxel_that_is_not_positive_and_finite_is_refused(voxel):
    with pytest.raises(ValueError, match="voxel must be positive and finite"):
        sm.downsample(cloud(10, 3), voxel)


def test_bad_inputs_are_refused_with_their_names():
    p = cloud(10, 3)
    with pytest.raises(TypeError, match="voxel must be a number"):
        sm.downsample(p, None)
    q = p.copy()
    q[7, 1] = np.nan
    with pytest.raises(ValueError, match=r"points\[7\] is not finite"):
        sm.downsample(q, 0.1)
    with pytest.raises(ValueError, match=r"points must have shape \(n, 2 or 3\)"):
        sm.downsample(np.zeros((4, 4)), 0.1)
    with pytest.raises(ValueError, match=r"points must have shape"):
        sm.downsample(np.zeros(6), 0.1)
    with pytest.raises(ValueError, match=r"origin must have shape \(3,\)"):
        sm.downsample(p, 0.1, origin=[0.0, 0.0])
    with pytest.raises(ValueError, match="origin must be finite"):
        sm.downsample(p, 0.1, origin=[0.0, np.inf, 0.0])
    with pytest.raises(TypeError, match="points must be real"):
        sm.downsample(p.astype(complex), 0.1)
    # A grid too fine for the points' distance from the origin: a cell index is infinite.
    with pytest.raises(ValueError, match="cell index is infinite"):
        sm.downsample(np.array([[1e300, 0.0], [-1e300, 0.0]]), 1e-300)


@pytest.mark.parametrize(
    ("dtype", "powers"), [(np.float64, [-1000, -500, 500, 1000]), (np.float32, [-100, 100])]
)
def test_the_whole_range_scales_exactly(dtype, powers):
    """Points and voxel scaled by 2ᵏ give the same cells and centroids scaled by 2ᵏ, bit for
    bit, anywhere in the dtype's normal range (no overflow or underflow inside)."""
    p = cloud(3_000, 3, seed=4).astype(dtype)
    base = sm.downsample(p, 0.1)
    for k in powers:
        s = dtype(2.0**k)
        got = sm.downsample(p * s, 0.1 * 2.0**k)
        assert got.shape == base.shape
        assert got.tobytes() == (base * s).tobytes(), k
