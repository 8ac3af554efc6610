"""The simulator's step written as Taichi kernels on its CPU backend: the peer of ``bench_sim.py``.

Taichi is what graphics researchers write such solvers in. This is the step of
``shapematch.sim.World`` for bodies without walls or contacts, exact polar rotation, no
plasticity and no damping, in any of the three modes, made as fast as we could in plain
Taichi:

* memberships stored cluster by cluster (the particle index, the split mass ``mᵢ / count``
  and the rest terms: ``q``, or the scaled, centred quadratic ``q̃``, with ``Ã_qq⁺`` as
  shapematch makes them, ``numpy.linalg.pinv`` with the same relative cut);
* one parallel kernel over the clusters (centre, ``A_pq`` and ``Ã_pq`` in one pass, the
  polar rotation by ``ti.polar_decompose``, the goals written into the memberships' slots),
  then one over the particles (the mean of its goals through a particle→membership index,
  symplectic Euler);
* float64 throughout, fields allocated once, kernels compiled before timing.

What it does not do, and shapematch does in the same row: the energy budget (the modified
energy held to its start; shapematch's step computes it every step), the finiteness check
that leaves the world unchanged on overflow, and the goals' fresh-or-stale bookkeeping. Its
results match shapematch's to rounding while the budget does not act (``max_deviation``).
"""

import time

import numpy as np


def _terms(q: np.ndarray, w: np.ndarray, mode: str) -> tuple[np.ndarray, float]:
    """A cluster's rest terms (rows) and scale: ``q`` itself, or the quadratic ``q̃``."""
    if mode != "quadratic":
        return q, 1.0
    scale = max(np.sqrt((w * (q**2).sum(1)).sum() / w.sum()), np.finfo(float).tiny)
    s = q / scale
    if q.shape[1] == 2:
        extra = np.stack([s[:, 0] ** 2, s[:, 1] ** 2, s[:, 0] * s[:, 1]], axis=1)
    else:
        x, y, z = s.T
        extra = np.stack([x * x, y * y, z * z, x * y, y * z, z * x], axis=1)
    extra = extra - (w[:, None] * extra).sum(0) / w.sum()
    return np.concatenate([s, extra], axis=1), scale


def _rest_data(pos, masses, clusters, mode):
    """A body's memberships (particle, split mass, rest terms) and clusters' data, stacked."""
    d = pos.shape[1]
    m = np.ones(len(pos)) if masses is None else np.asarray(masses, float)
    clusters = clusters or [list(range(len(pos)))]
    count = np.bincount(np.concatenate(clusters), minlength=len(pos))
    pid, w_all, t_all, aqq_all, scale_all = [], [], [], [], []
    for c in clusters:
        c = np.asarray(c)
        w = m[c] / count[c]
        q = pos[c] - (w[:, None] * pos[c]).sum(0) / w.sum()
        t, scale = _terms(q, w, mode)
        aqq_all.append((w[:, None, None] * t[:, :, None] * t[:, None, :]).sum(0))
        pid.append(c)
        w_all.append(w)
        t_all.append(t)
        scale_all.append(scale)
    aqq = np.stack(aqq_all)
    rcond = 1e-9 if mode == "quadratic" else d * np.finfo(float).eps
    inv = np.linalg.pinv(aqq, rcond=rcond, hermitian=True)
    sizes = np.array([len(c) for c in clusters])
    return (
        np.concatenate(pid),
        np.concatenate(w_all),
        np.concatenate(t_all),
        inv,
        aqq,
        np.asarray(scale_all),
        sizes,
    )


class TaichiWorld:
    """The bodies' step as Taichi kernels (``threads`` CPU threads)."""

    def __init__(self, bodies, gravity, threads: int):
        import taichi as ti

        ti.init(arch=ti.cpu, cpu_max_num_threads=threads, default_fp=ti.f64, log_level=ti.ERROR)
        d = bodies[0].dim
        modes = {b.mode for b in bodies}
        if len(modes) != 1:
            raise ValueError("one mode for every body")
        mode = modes.pop()
        if any(b.plasticity is not None or b.damping > 0 or b.rotation != "polar" for b in bodies):
            raise ValueError("the peer has no plasticity, damping or warm-started rotations")
        parts = {
            name: [] for name in ("x", "alpha", "pid", "w", "t", "inv", "aqq", "scale", "beta")
        }
        sizes = []
        # A body's rest data do not change when it is moved: made once per shape.
        made: dict = {}
        n0 = 0
        for b in bodies:
            pos = np.asarray(b.positions, float)
            key = (
                id(b.clusters),
                (pos - pos[0]).tobytes(),
                None if b.masses is None else id(b.masses),
            )
            if key not in made:
                made[key] = _rest_data(pos, b.masses, b.clusters, mode)
            pid, w, t, inv, aqq, scale, size = made[key]
            for name, value in (
                ("x", pos),
                ("alpha", np.full(len(pos), b.stiffness)),
                ("pid", pid + n0),
                ("w", w),
                ("t", t),
                ("inv", inv),
                ("aqq", aqq),
                ("scale", scale),
                ("beta", np.full(len(scale), b.beta)),
            ):
                parts[name].append(value)
            sizes.append(size)
            n0 += len(pos)
        x, alpha, pid, w_all, terms_all, inv_all, aqq_all, scale_all, beta_all = (
            np.concatenate(parts[name])
            for name in ("x", "alpha", "pid", "w", "t", "inv", "aqq", "scale", "beta")
        )
        start = np.concatenate([[0], np.cumsum(np.concatenate(sizes))])
        k = terms_all.shape[1]
        n, nc, nm = len(x), len(start) - 1, len(pid)
        # Particle → memberships, for the mean goal.
        by_particle = np.argsort(pid, kind="stable")
        slot_start = np.concatenate([[0], np.cumsum(np.bincount(pid, minlength=n))])

        vec = ti.types.vector(d, ti.f64)
        self.x = ti.Vector.field(d, ti.f64, n)
        self.v = ti.Vector.field(d, ti.f64, n)
        alpha_f = ti.field(ti.f64, n)
        slot_start_f = ti.field(ti.i32, n + 1)
        slots_f = ti.field(ti.i32, nm)
        pid_f = ti.field(ti.i32, nm)
        w_f = ti.field(ti.f64, nm)
        t_f = ti.Vector.field(k, ti.f64, nm)
        goal_f = ti.Vector.field(d, ti.f64, nm)
        start_f = ti.field(ti.i32, nc + 1)
        inv_f = ti.Matrix.field(k, k, ti.f64, nc)
        aqq_f = ti.Matrix.field(k, k, ti.f64, nc)
        scale_f = ti.field(ti.f64, nc)
        beta_f = ti.field(ti.f64, nc)
        for field, value in (
            (self.x, x),
            (self.v, np.zeros_like(x)),
            (alpha_f, alpha),
            (slot_start_f, slot_start.astype(np.int32)),
            (slots_f, by_particle.astype(np.int32)),
            (pid_f, pid.astype(np.int32)),
            (w_f, w_all),
            (t_f, terms_all),
            (start_f, np.asarray(start, np.int32)),
            (inv_f, inv_all),
            (aqq_f, aqq_all),
            (scale_f, scale_all),
            (beta_f, beta_all),
        ):
            field.from_numpy(value)
        g = vec(*gravity)
        quadratic, linear = mode == "quadratic", mode == "linear"

        @ti.kernel
        def goals():
            for c in range(nc):
                s, e = start_f[c], start_f[c + 1]
                # Centre and moments in one pass, about the first member (Σ w t = 0).
                x0 = self.x[pid_f[s]]
                ws = 0.0
                ps = vec(0.0)
                apq_t = ti.Matrix.zero(ti.f64, d, k)
                for j in range(s, e):
                    p = self.x[pid_f[j]] - x0
                    ws += w_f[j]
                    ps += w_f[j] * p
                    apq_t += (w_f[j] * p).outer_product(t_f[j])
                cm = x0 + ps / ws
                apq = ti.Matrix.zero(ti.f64, d, d)
                for a, b in ti.static(ti.ndrange(d, d)):
                    apq[a, b] = apq_t[a, b] * scale_f[c]
                r, _ = ti.polar_decompose(apq, ti.f64)
                tt = ti.Matrix.zero(ti.f64, d, k)
                if ti.static(quadratic):
                    tt = beta_f[c] * (apq_t @ inv_f[c])
                    for a, b in ti.static(ti.ndrange(d, d)):
                        tt[a, b] += (1.0 - beta_f[c]) * r[a, b] * scale_f[c]
                elif ti.static(linear):
                    # The fit scaled to the rest shape's size, as shapematch's linear mode.
                    fit = apq_t @ inv_f[c]
                    fitted = (fit @ aqq_f[c] @ fit.transpose()).trace()
                    tt = r
                    if fitted > 0:
                        size = aqq_f[c].trace()
                        tt = beta_f[c] * ti.sqrt(size / fitted) * fit + (1.0 - beta_f[c]) * r
                else:
                    tt = r
                for j in range(s, e):
                    goal_f[j] = tt @ t_f[j] + cm

        @ti.kernel
        def advance(h: ti.f64):
            for i in range(n):
                mean = vec(0.0)
                for j in range(slot_start_f[i], slot_start_f[i + 1]):
                    mean += goal_f[slots_f[j]]
                mean /= slot_start_f[i + 1] - slot_start_f[i]
                self.v[i] += alpha_f[i] * (mean - self.x[i]) / h + g * h
                self.x[i] += h * self.v[i]

        self._goals, self._advance, self._sync = goals, advance, ti.sync

    def step(self, h: float) -> None:
        self._goals()
        self._advance(h)
        self._sync()

    @property
    def positions(self) -> np.ndarray:
        return self.x.to_numpy()


def rate(world: TaichiWorld, h: float, steps: int) -> float:
    """Steps per second over ``steps`` steps, after one to compile and warm up."""
    world.step(h)
    t0 = time.perf_counter()
    for _ in range(steps):
        world.step(h)
    return steps / (time.perf_counter() - t0)


def max_deviation(bodies, gravity, h: float, steps: int, threads: int) -> float:
    """Largest distance between this peer's and shapematch's positions after ``steps`` steps."""
    from shapematch.sim import World

    peer = TaichiWorld(bodies, gravity, threads)
    ours = World(len(gravity), gravity=gravity)
    for b in bodies:
        ours.add(b)
    for _ in range(steps):
        peer.step(h)
    ours.step(h, steps)
    return float(np.abs(peer.positions - ours.positions).max())
