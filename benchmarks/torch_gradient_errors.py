"""Gradient errors on the degenerate classes: shapematch.torch, roma and a torch.linalg.svd
Kabsch against 60-digit mpmath central differences of the exact optimum.

Two losses per class, both in float64: the RMSD after the rigid fit (its gradient exists
where the fit is unique and the RMSD is not 0), and ⟨G, R⟩ for a fixed random G (it exists
where the rotation is unique: σ₂ + σ̃₃ > 0). The source is 6 points ±eᵢ/√2, the target
x Aᵀ + offset (exact images), so that H = Aᵀ has the class's singular values; the reference
is the full gradient in both point sets by central differences (step 1e-20 at 60 digits) of
the exact optimum. The table prints, per peer, max |ours − exact| / max |exact| over both
gradients, "nan" where a gradient has a NaN or Inf, and "—" where the derivative does not
exist (there only finiteness is reported). Run: ``python benchmarks/torch_gradient_errors.py``.
"""

from __future__ import annotations

from collections.abc import Callable

import mpmath
import numpy as np
import torch

import shapematch.torch as smt

mp = mpmath.mp
Loss = Callable[[torch.Tensor, torch.Tensor], tuple[torch.Tensor, torch.Tensor]]


def rotation(rng: np.random.Generator) -> np.ndarray:
    q, r = np.linalg.qr(rng.standard_normal((3, 3)))
    q = q * np.sign(np.diag(r))
    return q if np.linalg.det(q) > 0 else q * [-1.0, 1.0, 1.0]


def classes() -> dict[str, tuple[np.ndarray, np.ndarray, bool, bool]]:
    """name → (source, target, whether the RMSD is differentiable, whether R is unique).
    Where R is not unique the RMSD, a minimum over the fits, has a kink; at RMSD 0 too."""
    rng = np.random.default_rng(0)
    e = np.concatenate([np.eye(3), -np.eye(3)]) / np.sqrt(2)
    cases = {
        "generic": ([3.0, 2.0, 1.0], 0.0, True, True),
        "repeated σ₂ = σ₃": ([2.0, 1.0, 1.0], 0.0, True, True),
        "all repeated (scaled copy)": ([2.0, 2.0, 2.0], 0.0, True, True),
        "near reflection det → 0⁺": ([2.0, 1.0, 1e-7], 0.0, True, True),
        "near reflection det → 0⁻": ([2.0, 1.0, -1e-7], 0.0, True, True),
        "planar target (σ₃ = 0)": ([2.0, 1.0, 0.0], 0.0, True, True),
        "far offset 1e6": ([3.0, 2.0, 1.0], 1e6, True, True),
        "rigid copy (RMSD 0)": ([1.0, 1.0, 1.0], 0.0, False, True),
        "σ₂ = −σ̃₃ (det < 0)": ([2.0, 1.0, -1.0], 0.0, False, False),
        "collinear target (rank 1)": ([2.0, 0.0, 0.0], 0.0, False, False),
    }
    out = {}
    for name, (s, offset, smooth, unique) in cases.items():
        a = rotation(rng) @ np.diag(s) @ rotation(rng).T
        # Exact images (no noise, which would move the input off its class), translated.
        target = e @ a.T + offset + rng.standard_normal(3)
        out[name] = (e.copy(), target, smooth, unique)
    return out


def exact_losses(x, y, g) -> tuple[mpmath.mpf, mpmath.mpf]:
    """RMSD and ⟨G, R⟩ of the exact rigid optimum, for mp matrices."""
    n = x.rows
    xc = [sum(x[i, k] for i in range(n)) / n for k in range(3)]
    yc = [sum(y[i, k] for i in range(n)) / n for k in range(3)]
    h = mp.matrix(3, 3)
    for a in range(3):
        for b in range(3):
            h[a, b] = sum((x[i, a] - xc[a]) * (y[i, b] - yc[b]) for i in range(n))
    u, _, vt = mp.svd_r(h)
    fix = mp.eye(3)
    fix[2, 2] = mp.sign(mp.det(vt.T * u.T)) or 1
    r = vt.T * fix * u.T
    e2 = mp.mpf(0)
    for i in range(n):
        px = r * mp.matrix([x[i, k] - xc[k] for k in range(3)])
        e2 += sum((y[i, k] - yc[k] - px[k]) ** 2 for k in range(3))
    inner = sum(mp.mpf(g[a, b]) * r[a, b] for a in range(3) for b in range(3))
    return mp.sqrt(e2 / n), inner


def exact_gradients(x: np.ndarray, y: np.ndarray, g: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(∂RMSD, ∂⟨G, R⟩), each (2, n, 3) for (source, target)."""
    with mp.workdps(60):
        step = mp.mpf("1e-20")
        base = [mp.matrix(x.tolist()), mp.matrix(y.tolist())]
        grads = np.zeros((2, 2, *x.shape))
        for side in range(2):
            for i, k in np.ndindex(*x.shape):
                ends = []
                for sign in (1, -1):
                    moved = [m.copy() for m in base]
                    moved[side][i, k] += sign * step
                    ends.append(exact_losses(*moved, g))
                for which in range(2):
                    grads[which, side, i, k] = float((ends[0][which] - ends[1][which]) / (2 * step))
    return grads[0], grads[1]


def ours(x: torch.Tensor, y: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    return smt.rmsd(x, y), smt.align(x, y).rotation


def _moved_rmsd(x, y, r, t):
    return ((x @ r.mT + t - y).square().sum(-1).mean()).sqrt()


def roma_registration(x: torch.Tensor, y: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    import roma

    r, t = roma.rigid_points_registration(x, y)
    return _moved_rmsd(x, y, r, t), r


def roma_svd(x: torch.Tensor, y: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    import roma

    xc, yc = x - x.mean(0), y - y.mean(0)
    r = roma.special_procrustes(yc.T @ xc, method="svd")
    return _moved_rmsd(x, y, r, y.mean(0) - r @ x.mean(0)), r


def torch_kabsch(x: torch.Tensor, y: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    xc, yc = x - x.mean(0), y - y.mean(0)
    u, _, vh = torch.linalg.svd(xc.T @ yc)
    fix = torch.ones(3, dtype=x.dtype)
    fix[-1] = torch.sign(torch.linalg.det(u @ vh))
    r = ((u * fix) @ vh).T
    return _moved_rmsd(x, y, r, y.mean(0) - r @ x.mean(0)), r


PEERS: dict[str, Loss] = {
    "shapematch.torch": ours,
    "roma rigid_points_registration": roma_registration,
    'roma special_procrustes("svd")': roma_svd,
    "torch.linalg.svd Kabsch": torch_kabsch,
}


def peer_gradients(peer: Loss, x: np.ndarray, y: np.ndarray, g: np.ndarray):
    out = []
    for which in range(2):
        xt = torch.tensor(x, requires_grad=True)
        yt = torch.tensor(y, requires_grad=True)
        losses = peer(xt, yt)
        loss = losses[0] if which == 0 else (torch.tensor(g) * losses[1]).sum()
        gx, gy = torch.autograd.grad(loss, (xt, yt))
        out.append(np.stack([gx.numpy(), gy.numpy()]))
    return out


def cell(got: np.ndarray, exact: np.ndarray | None) -> str:
    if not np.isfinite(got).all():
        return "nan"
    if exact is None:
        return "— (finite)"
    return f"{np.abs(got - exact).max() / np.abs(exact).max():.1e}"


def main() -> None:
    g = np.random.default_rng(1).standard_normal((3, 3))
    rows = []
    for name, (x, y, smooth, unique) in classes().items():
        exact = exact_gradients(x, y, g)
        cells = []
        for peer in PEERS.values():
            got = peer_gradients(peer, x, y, g)
            rmsd_cell = cell(got[0], exact[0] if smooth else None)
            cells.append(f"{rmsd_cell} / {cell(got[1], exact[1] if unique else None)}")
        rows.append((name, cells))
    print("| class | " + " | ".join(PEERS) + " |")
    print("|---|" + "---|" * len(PEERS))
    for name, cells in rows:
        print(f"| {name} | " + " | ".join(cells) + " |")
    print("\nEach cell: RMSD gradient's error / ⟨G, R⟩ gradient's error, relative to max |exact|.")


if __name__ == "__main__":
    main()
