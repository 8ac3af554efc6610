"""A fully vectorised NumPy reference of one shape-matching step (Müller et al. 2005).

No Python loop over particles or clusters: every cluster quantity is a segmented sum over a
flat list of (cluster, particle) memberships (``np.add.at``), rotations come from LAPACK's
batched SVD, inverses from ``numpy.linalg.pinv``. Each step ends with the energy budget of
``World.step`` (the modified energy held to its start, by scaling the velocities that depart
from each body's rigid motion). Independent of shapematch's code; used to check the Rust step
to rounding, and as the NumPy baseline of the simulator benchmark.
"""

from __future__ import annotations

import numpy as np


class ReferenceWorld:
    """Bodies without walls or contacts, exact polar rotation, no plasticity."""

    def __init__(self, dim: int, gravity=None):
        self.d = dim
        self.slack = 0.0  # how far the modified energy lies below its start
        self._goals = None  # (membership goals, mean goals) of the current positions
        self.gravity = np.zeros(dim) if gravity is None else np.asarray(gravity, float)
        self._x = np.zeros((0, dim))
        self.v = np.zeros((0, dim))
        self.body = np.zeros(0, int)
        self.m = np.zeros(0)
        self.alpha = np.zeros(0)
        self.cid = np.zeros(0, int)  # cluster of each membership
        self.pid = np.zeros(0, int)  # particle of each membership
        self.mode: list[tuple[str, float]] = []  # per cluster
        self.rest = np.zeros((0, dim))

    def add(self, positions, velocities, masses, clusters, mode, beta, stiffness):
        n0, c0 = len(self.x), len(self.mode)
        positions = np.asarray(positions, float)
        n = len(positions)
        clusters = clusters or [list(range(n))]
        self.body = np.concatenate([self.body, np.full(n, self.body.max(initial=-1) + 1)])
        self.x = np.vstack([self.x, positions])
        self.rest = np.vstack([self.rest, positions])
        self.v = np.vstack([self.v, np.zeros_like(positions) if velocities is None else velocities])
        self.m = np.concatenate([self.m, np.ones(n) if masses is None else masses])
        self.alpha = np.concatenate([self.alpha, np.full(n, stiffness)])
        sizes = [len(c) for c in clusters]
        self.cid = np.concatenate([self.cid, np.repeat(np.arange(c0, c0 + len(clusters)), sizes)])
        self.pid = np.concatenate(
            [self.pid, n0 + np.concatenate([np.asarray(c) for c in clusters])]
        )
        self.mode += [(mode, beta)] * len(clusters)

    @property
    def x(self) -> np.ndarray:
        return self._x

    @x.setter
    def x(self, value: np.ndarray) -> None:
        self._x, self._goals, self.slack = value, None, 0.0

    # -- segmented helpers over memberships -------------------------------------------------
    def _sum(self, values: np.ndarray) -> np.ndarray:
        out = np.zeros((len(self.mode), *values.shape[1:]))
        np.add.at(out, self.cid, values)
        return out

    def goals(self) -> tuple[np.ndarray, np.ndarray]:
        """The goal of every membership, and every particle's mean goal."""
        d, cid, pid = self.d, self.cid, self.pid
        count = np.bincount(pid, minlength=len(self.x))
        w = self.m[pid] / count[pid]  # split masses
        total = self._sum(w)
        rest_cm = self._sum(w[:, None] * self.rest[pid]) / total[:, None]
        q = self.rest[pid] - rest_cm[cid]
        cm = self._sum(w[:, None] * self.x[pid]) / total[:, None]
        p = self.x[pid] - cm[cid]
        apq = self._sum(w[:, None, None] * p[:, :, None] * q[:, None, :])
        u, _, vt = np.linalg.svd(apq)
        fix = np.ones((len(apq), d))
        fix[:, -1] = np.sign(np.linalg.det(u @ vt))
        r = u @ (fix[:, :, None] * vt)  # polar rotation
        aqq = self._sum(w[:, None, None] * q[:, :, None] * q[:, None, :])
        lin = apq @ np.linalg.pinv(aqq, hermitian=True)
        ok = np.ones(len(lin), bool)
        # The fitted shape scaled to the rest shape's size, sum w |q|^2, as in the simulator
        # (cluster.rs, size_preserving).
        fitted = self._sum(w * (np.einsum("mij,mj->mi", lin[cid], q) ** 2).sum(1))
        rest = self._sum(w * (q**2).sum(1))
        ok &= fitted > 0
        lin = lin * np.sqrt(rest / np.where(ok, fitted, 1.0))[:, None, None]
        modes = np.array([m for m, _ in self.mode])
        beta = np.array([b for _, b in self.mode])[:, None, None]
        t = np.where(
            (modes == "linear")[:, None, None] & ok[:, None, None], beta * lin + (1 - beta) * r, r
        )
        g = np.einsum("mij,mj->mi", t[cid], q) + cm[cid]
        quad = modes == "quadratic"
        if quad.any():
            if d == 2:
                extra = np.stack([q[:, 0] ** 2, q[:, 1] ** 2, q[:, 0] * q[:, 1]], axis=1)
            else:
                x, y, z = q.T
                extra = np.stack([x * x, y * y, z * z, x * y, y * z, z * x], axis=1)
            extra = extra - (self._sum(w[:, None] * extra) / total[:, None])[cid]
            qt = np.concatenate([q, extra], axis=1)
            aqq_t = self._sum(w[:, None, None] * qt[:, :, None] * qt[:, None, :])
            apq_t = self._sum(w[:, None, None] * p[:, :, None] * qt[:, None, :])
            at = apq_t @ np.linalg.pinv(aqq_t, hermitian=True)
            rt = np.zeros_like(at)
            rt[:, :, :d] = r
            tt = beta * at + (1 - beta) * rt
            gq = np.einsum("mij,mj->mi", tt[cid], qt) + cm[cid]
            g = np.where(quad[cid][:, None], gq, g)
        out = np.zeros_like(self.x)
        np.add.at(out, pid, g)
        return g, out / count[:, None]

    def modified_energy(self, h: float):
        """E - (h/2) sum v.grad U, the sum of its terms' magnitudes, and grad U."""
        if self._goals is None:
            self._goals = self.goals()
        g, mean = self._goals
        x, v, m, pid = self.x, self.v, self.m, self.pid
        w = m[pid] / np.bincount(pid, minlength=len(x))[pid]
        shape = self.alpha[pid] / (2 * h * h) * w * ((g - x[pid]) ** 2).sum(1)
        grad = (self.alpha * m / h**2)[:, None] * (x - mean) - m[:, None] * self.gravity
        terms = [0.5 * m * (v**2).sum(1), -m * (x @ self.gravity), -0.5 * h * (v * grad).sum(1)]
        total = shape.sum() + sum(t.sum() for t in terms)
        size = shape.sum() + sum(np.abs(t).sum() for t in terms)
        return total, size, grad

    def rigid_velocities(self) -> np.ndarray:
        """Each body's v_cm + omega x r, omega = pinv(I) L, in 3D (2D embedded)."""
        out = np.zeros_like(self.v)
        for b in range(self.body.max(initial=-1) + 1):
            k = self.body == b
            m, x, v = self.m[k], self.x[k], self.v[k]
            xc, vc = m @ x / m.sum(), m @ v / m.sum()
            r = np.zeros((len(m), 3))
            r[:, : self.d] = x - xc
            u = np.zeros((len(m), 3))
            u[:, : self.d] = v
            ang = m @ np.cross(r, u)
            inertia = np.einsum("i,ij,ik->jk", m, r, r)
            inertia = np.trace(inertia) * np.eye(3) - inertia
            spin = np.cross(np.linalg.pinv(inertia, hermitian=True) @ ang, r)
            out[k] = vc + spin[:, : self.d]
        return out

    def step(self, h: float) -> None:
        start, size0, _ = self.modified_energy(h)
        g = self._goals[1]
        self.v = self.v + self.alpha[:, None] * (g - self.x) / h + h * self.gravity
        self._x, self._goals = self.x + h * self.v, None
        end, size1, grad = self.modified_energy(h)
        budget = start + self.slack
        if end <= budget + 64 * np.finfo(float).eps * max(size0, size1):
            self.slack = max(budget - end, 0.0)
            return
        self.slack = 0.0
        rigid = self.rigid_velocities()
        u = self.v - rigid
        a = 0.5 * (self.m * (u**2).sum(1)).sum()
        b = (self.m * (rigid * u).sum(1)).sum() - 0.5 * h * (u * grad).sum()
        c = end - a - b - budget
        disc = b * b - 4 * a * c
        top = (-b + np.sqrt(max(disc, 0.0))) / (2 * a)
        s = min(top, 1.0) if disc >= 0 and top >= 0 else float(np.clip(-b / (2 * a), 0, 1))
        self.v = rigid + s * u
