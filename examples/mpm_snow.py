"""MPM snow (Stomakhin et al. 2013)
================================

2D MLS-MPM snow (Stomakhin et al. 2013, "A material point method for snow simulation"):
a snowball thrown against a wall.

Every step takes the SVD of all particles' deformation gradients at once —
``shapematch.svd(F, rotations=True)`` — for the plasticity clamp Σ ∈ [1 − θ_c, 1 + θ_s] and
the fixed-corotated stress with R = U Vᵀ. The transfer is moving least squares MPM (Hu et al.
2018), vectorised with NumPy (no Python loop over particles). Parameters from the paper:
θ_c = 2.5e-2, θ_s = 7.5e-3, ξ = 10, E₀ = 1.4e5, ν = 0.2, ρ₀ = 400.

    python examples/mpm_snow.py [PICTURE.png] [--steps N] [--out snow.gif] [--bench]

With ``PICTURE.png`` it draws the snowball at four moments 0.1 s apart there instead of the
animation (the gallery's picture, as every example takes its picture's path first);
``--bench`` times particle-steps per second with shapematch's batched SVD against
``numpy.linalg.svd`` on the same scene.
"""

from __future__ import annotations

import argparse
import time
from dataclasses import dataclass

import numpy as np

import shapematch as sm

THETA_C, THETA_S, XI = 2.5e-2, 7.5e-3, 10.0
E0, NU, RHO0 = 1.4e5, 0.2, 400.0
MU0 = E0 / (2 * (1 + NU))
LAMBDA0 = E0 * NU / ((1 + NU) * (1 - 2 * NU))
GRAVITY = -9.8


def svd_shapematch(f: np.ndarray):
    return sm.svd(f, rotations=True)


def svd_numpy(f: np.ndarray):
    """numpy.linalg.svd turned into the rotation convention (det U = det V = +1, the sign on
    the smallest singular value), which is what the clamp and R = U Vᵀ expect."""
    u, s, vh = np.linalg.svd(f)
    flip = np.linalg.det(u) * np.linalg.det(vh) < 0
    u = u.copy()
    s = s.copy()
    u[flip, :, -1] *= -1
    s[flip, -1] *= -1
    bad_u = np.linalg.det(u) < 0  # both improper: flip both (U diag V unchanged)
    u[bad_u, :, -1] *= -1
    vh = vh.copy()
    vh[bad_u, -1, :] *= -1
    return u, s, vh


@dataclass
class Snow:
    """Particles (positions x, velocities v, affine C, elastic F, plastic volume Jp) on an
    n×n grid over the unit square."""

    x: np.ndarray
    v: np.ndarray
    C: np.ndarray
    F: np.ndarray
    Jp: np.ndarray
    n: int
    p_mass: float
    p_vol: float
    grid_mass: np.ndarray | None = None

    @classmethod
    def snowball(cls, particles: int = 3000, n: int = 64, seed: int = 0, start=(0.3, 0.5)) -> Snow:
        rng = np.random.default_rng(seed)
        r = 0.12 * np.sqrt(rng.uniform(0, 1, particles))
        a = rng.uniform(0, 2 * np.pi, particles)
        x = np.column_stack([start[0] + r * np.cos(a), start[1] + r * np.sin(a)])
        v = np.tile([6.0, -1.0], (particles, 1))
        dx = 1 / n
        p_vol = (dx * 0.5) ** 2
        return cls(
            x,
            v,
            np.zeros((particles, 2, 2)),
            np.tile(np.eye(2), (particles, 1, 1)),
            np.ones(particles),
            n,
            p_vol * RHO0,
            p_vol,
        )

    def step(self, dt: float, svd=svd_shapematch) -> None:
        n, inv_dx = self.n, float(self.n)
        dx = 1 / n
        base = (self.x * inv_dx - 0.5).astype(int)
        fx = self.x * inv_dx - base
        w = [0.5 * (1.5 - fx) ** 2, 0.75 - (fx - 1) ** 2, 0.5 * (fx - 0.5) ** 2]
        # Deformation update and plasticity (Stomakhin et al. 2013, §7).
        f = (np.eye(2) + dt * self.C) @ self.F
        u, sig, vh = svd(f)
        clamped = np.clip(sig, 1 - THETA_C, 1 + THETA_S)
        self.Jp = self.Jp * np.prod(sig, axis=1) / np.prod(clamped, axis=1)
        self.F = u @ (clamped[:, :, None] * vh)
        h = np.exp(XI * (1 - self.Jp))
        mu, la = MU0 * h, LAMBDA0 * h
        j = np.prod(clamped, axis=1)
        r = u @ vh
        stress = 2 * mu[:, None, None] * (self.F - r) @ np.swapaxes(self.F, 1, 2)
        stress += (la * (j - 1) * j)[:, None, None] * np.eye(2)
        stress *= -dt * self.p_vol * 4 * inv_dx * inv_dx
        affine = stress + self.p_mass * self.C
        grid_mv = np.zeros((n * n, 2))
        grid_m = np.zeros(n * n)
        for i in range(3):  # the 3x3 stencil (9 vectorised passes over all particles)
            for k in range(3):
                offset = np.array([i, k])
                dpos = (offset - fx) * dx
                weight = w[i][:, 0] * w[k][:, 1]
                cell = (base[:, 0] + i) * n + base[:, 1] + k
                mv = weight[:, None] * (
                    self.p_mass * self.v + np.einsum("pij,pj->pi", affine, dpos)
                )
                np.add.at(grid_mv, cell, mv)
                np.add.at(grid_m, cell, weight * self.p_mass)
        self.grid_mass = grid_m.reshape(n, n)
        gv = np.zeros_like(grid_mv)
        has = grid_m > 0
        gv[has] = grid_mv[has] / grid_m[has, None]
        gv[has, 1] += dt * GRAVITY
        gv = gv.reshape(n, n, 2)
        gv[:3, :, 0] = np.maximum(gv[:3, :, 0], 0)  # walls: no velocity into them
        gv[-3:, :, 0] = np.minimum(gv[-3:, :, 0], 0)
        gv[:, :3, 1] = np.maximum(gv[:, :3, 1], 0)
        gv[:, -3:, 1] = np.minimum(gv[:, -3:, 1], 0)
        gv = gv.reshape(n * n, 2)
        new_v = np.zeros_like(self.v)
        new_c = np.zeros_like(self.C)
        for i in range(3):
            for k in range(3):
                dpos = (np.array([i, k]) - fx) * dx
                weight = (w[i][:, 0] * w[k][:, 1])[:, None]
                g = gv[(base[:, 0] + i) * n + base[:, 1] + k]
                new_v += weight * g
                new_c += 4 * inv_dx * inv_dx * weight[:, :, None] * g[:, :, None] * dpos[:, None, :]
        self.v, self.C = new_v, new_c
        self.x = self.x + dt * self.v


DT = 1e-4


def run(steps: int, svd=svd_shapematch, particles: int = 3000, every: int = 0, start=(0.3, 0.5)):
    snow = Snow.snowball(particles, start=start)
    frames = [snow.x.copy()]
    for s in range(steps):
        snow.step(DT, svd)
        if every and (s + 1) % every == 0:
            frames.append(snow.x.copy())
    return snow, frames


#: The picture's snapshots: every ``PICTURE_EVERY`` steps up to ``PICTURE_STEPS``.
PICTURE_STEPS = 3000
PICTURE_EVERY = 1000


def compute() -> dict[str, np.ndarray]:
    _, frames = run(PICTURE_STEPS, every=PICTURE_EVERY)
    return {
        "positions": np.stack(frames),
        "time": np.arange(len(frames)) * PICTURE_EVERY * DT,
    }


def draw(data: dict[str, np.ndarray], out: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(data["time"]), figsize=(16, 3.6), constrained_layout=True)
    for ax, pos, t in zip(axes, data["positions"], data["time"]):
        ax.scatter(pos[:, 0], pos[:, 1], s=1, color="#5d6d7e")
        ax.set_xlim(0, 1)
        ax.set_ylim(0, 1)
        ax.set_aspect("equal")
        ax.set_title(f"MPM snowball, t = {t:.2f} s")
    fig.savefig(out, dpi=90)
    plt.close(fig)


def main() -> None:
    parser = argparse.ArgumentParser(description="MPM snow (Stomakhin et al. 2013)")
    parser.add_argument("--steps", type=int, default=3000)
    parser.add_argument("--out", default="snow.gif")
    parser.add_argument("picture", nargs="?")
    parser.add_argument("--bench", action="store_true")
    args = parser.parse_args()
    if args.picture:
        draw(compute(), args.picture)
        print(f"wrote {args.picture}")
        return
    if args.bench:
        for name, svd in (("shapematch.svd", svd_shapematch), ("numpy.linalg.svd", svd_numpy)):
            snow = Snow.snowball(20_000, n=128)
            t0 = time.perf_counter()
            for _ in range(20):
                snow.step(DT, svd)
            t = time.perf_counter() - t0
            f = snow.F
            ts = min(time_svd(svd, f) for _ in range(3))
            print(
                f"{name:<18} {20 * len(snow.x) / t:12,.0f} particle-steps/s  "
                f"(SVD alone {ts / len(f) * 1e9:6.1f} ns/particle)"
            )
        return
    every = max(1, args.steps // 150)
    snow, frames = run(args.steps, every=every)
    from shapematch.plot import write_animation

    write_animation(
        frames,
        [slice(None)],
        args.out,
        colors=["#5d6d7e"],
        view=(0, 1, 0, 1),
        title="MPM snowball",
        labels=("snow",),
        times=[k * every * DT for k in range(len(frames))],
    )
    print(f"wrote {args.out}: {len(snow.x)} particles, {args.steps} steps of {DT} s")


def time_svd(svd, f):
    t0 = time.perf_counter()
    svd(f)
    return time.perf_counter() - t0


if __name__ == "__main__":
    main()
