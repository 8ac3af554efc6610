"""Atom reordering on 1,000-atom molecules: `sm.reorder` against the `rmsd` package's default
`reorder_inertia_hungarian` (library calls, the same data, one run).

Each molecule is copied with its atoms shuffled within their elements (C, H, N, O), turned,
moved and given 0.01 Å of noise (``--noise``). Prints each method's best time of 3, the
ratio, the RMSD of the matching it returns (from one independent float64 Kabsch) against
that of the true matching, and the time per start (ours: the automatic starts, inertia sign
combinations plus the degenerate-moment samples; rmsd: its 8 axis reflections). Run:
``python benchmarks/bench_reorder.py [--noise 0.1]``.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

import shapematch as sm
from shapematch import _reorder, _reorder_starts

ELEMENTS = np.array(["C", "H", "N", "O"])
NUMBERS = {"C": 6, "H": 1, "N": 7, "O": 8}


def kabsch_rmsd(x: np.ndarray, y: np.ndarray) -> float:
    x, y = x - x.mean(0), y - y.mean(0)
    u, _, vt = np.linalg.svd(y.T @ x)
    r = u @ np.diag([1.0, 1.0, np.sign(np.linalg.det(u @ vt))]) @ vt
    return float(np.sqrt(((x @ r.T - y) ** 2).sum(1).mean()))


def spaced(rng, n: int, half_axes, gap: float) -> np.ndarray:
    """``n`` points in an ellipsoid, no two closer than ``gap`` (a packed globule)."""
    out = np.zeros((0, 3))
    while len(out) < n:
        p = rng.uniform(-1, 1, (4 * n, 3))
        p = p[(p**2).sum(1) <= 1] * half_axes
        for q in p:
            if len(out) == n:
                break
            if not len(out) or np.min(((out - q) ** 2).sum(1)) >= gap**2:
                out = np.vstack([out, q])
    return out


def molecules(rng) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Points and elements of each 1,000-atom molecule."""

    def random_elements(n: int) -> np.ndarray:
        return rng.choice(ELEMENTS, n, p=[0.4, 0.45, 0.07, 0.08])

    steps = rng.standard_normal((1000, 3))
    chain = np.cumsum(1.5 * steps / np.linalg.norm(steps, axis=1, keepdims=True), axis=0)
    globule = spaced(rng, 1000, np.array([9.0, 7.5, 6.0]), 1.0)
    # A tube: 40 rings of 25 atoms, every other ring turned by half a step, one element per
    # ring: a symmetric top, whose inertia frame may turn freely about the axis.
    a = 2 * np.pi * np.arange(25) / 25
    rings = [
        np.column_stack(
            [6 * np.cos(a + k * np.pi / 25), 6 * np.sin(a + k * np.pi / 25), np.full(25, 1.2 * k)]
        )
        for k in range(40)
    ]
    tube_elements = np.repeat(ELEMENTS[np.arange(40) % 4], 25)
    # A simple cubic lattice, 10 x 10 x 10 at 1.5 Å, elements by shell around the centre: a
    # spherical top (every frame is an inertia frame).
    cells = np.stack(np.meshgrid(*[np.arange(10.0)] * 3, indexing="ij"), -1).reshape(-1, 3)
    shell = ((cells - 4.5) ** 2).sum(1).astype(int)
    return {
        "chain (random walk)": (chain, random_elements(1000)),
        "globule (ellipsoid)": (globule, random_elements(1000)),
        "tube (sym. top)": (np.vstack(rings), tube_elements),
        "lattice (sph. top)": (1.5 * cells, ELEMENTS[shell % 4]),
    }


def best(f, repeat: int = 3):
    times, out = [], None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = f()
        times.append(time.perf_counter() - t0)
    return min(times), out


def starts(x: np.ndarray, y: np.ndarray, elements, te) -> int:
    """How many automatic starts sm.reorder tries on this pair."""
    groups = _reorder._groups((elements, te), len(x))
    centred = [(p - p.mean(0))[None] for p in (x, y)]
    frames = _reorder_starts.element_frames(*centred, groups)
    return len(_reorder_starts.inertia_starts(*frames, 0, 0, False))


def main() -> None:
    try:
        import rmsd
    except ImportError:
        raise SystemExit("the peer is the rmsd package: pip install rmsd==1.7.0") from None
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--noise", type=float, default=0.01, help="Å, Gaussian per coordinate")
    noise = parser.parse_args().noise
    rng = np.random.default_rng(0)
    print(
        f"1,000 atoms (C, H, N, O), copy shuffled within elements, turned, moved, {noise} Å noise"
    )
    print(
        f"{'molecule':<21}{'method':<24}{'time':>9}{'ratio':>8}{'RMSD':>9}{'true':>9}"
        f"{'starts':>8}{'per start':>11}"
    )
    for name, (x, elements) in molecules(rng).items():
        compare(name, x, elements, rng, rmsd, noise)


def compare(name: str, x: np.ndarray, elements: np.ndarray, rng, rmsd, noise: float) -> None:
    order = np.arange(len(x))
    for el in ELEMENTS:
        idx = np.flatnonzero(elements == el)
        order[idx] = rng.permutation(idx)
    turn = sm.polar(rng.standard_normal((3, 3))).rotation
    y = (x @ turn.T + 5.0 + rng.normal(scale=noise, size=x.shape))[order]
    te = elements[order]
    truth = kabsch_rmsd(x, y[np.argsort(order)])
    t_ours, found = best(lambda: sm.reorder(x, y, elements=(elements, te)))
    nums, tnums = (np.array([NUMBERS[e] for e in els]) for els in (elements, te))
    t_peer, view = best(lambda: rmsd.reorder_inertia_hungarian(nums, tnums, x.copy(), y.copy()))
    k = starts(x, y, elements, te)
    rows = [
        ("shapematch.reorder", t_ours, kabsch_rmsd(x, y[found.permutation]), k),
        ("rmsd inertia-hungarian", t_peer, kabsch_rmsd(x, y[view]), 8),
    ]
    for method, t, r, k in rows:
        print(
            f"{name:<21}{method:<24}{t * 1e3:7.0f} ms{t / t_ours:7.1f}x{r:9.4f}{truth:9.4f}"
            f"{k:8d}{t / k * 1e3:8.1f} ms"
        )


if __name__ == "__main__":
    main()
