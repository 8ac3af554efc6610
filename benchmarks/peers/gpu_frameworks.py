"""The SVD peers from the GPU frameworks, on CPU: ``warp`` (``wp.svd3``/``wp.svd2``, one
thread) or ``taichi`` (``ti.svd``, ``--threads`` threads). Run by ``bench_peers.py`` in its
own process (each framework starts its own runtime and compiler); prints
``case ns_per_item worst_error`` lines, errors as in ``bench_peers.py``.

``python peers/gpu_frameworks.py warp|taichi COUNT THREADS``
"""

import sys
import time

import numpy as np


def reconstruction(a, u, s, v) -> float:
    a64 = a.astype(np.float64)
    rec = u.astype(np.float64) @ (s.astype(np.float64)[..., :, None] * np.swapaxes(v, -1, -2))
    norm = np.linalg.norm(a64, axis=(-2, -1))
    err = np.linalg.norm(rec - a64, axis=(-2, -1)) / np.where(norm == 0, 1, norm)
    return float(np.nanmax(np.where(np.isfinite(err), err, np.inf)))


def polar_error(a, r) -> float:
    u, _, vh = np.linalg.svd(a.astype(np.float64))
    d = np.sign(np.linalg.det(u @ vh))
    u[..., :, -1] *= d[..., None]
    ref = u @ vh
    err = np.linalg.norm(r.astype(np.float64) - ref, axis=(-2, -1))
    return float(np.max(np.where(np.isfinite(err), err, np.inf)))


def timed(f) -> float:
    f()  # compile and warm up
    best = float("inf")
    for _ in range(3):
        t0 = time.perf_counter()
        f()
        best = min(best, time.perf_counter() - t0)
    return best


def run_warp(count: int) -> None:
    import warp as wp

    wp.config.quiet = True
    wp.init()

    @wp.kernel
    def svd3(
        a: wp.array(dtype=wp.mat33),
        u: wp.array(dtype=wp.mat33),
        s: wp.array(dtype=wp.vec3),
        v: wp.array(dtype=wp.mat33),
    ):
        i = wp.tid()
        uu = wp.mat33()
        ss = wp.vec3()
        vv = wp.mat33()
        wp.svd3(a[i], uu, ss, vv)
        u[i] = uu
        s[i] = ss
        v[i] = vv

    @wp.kernel
    def svd2(
        a: wp.array(dtype=wp.mat22),
        u: wp.array(dtype=wp.mat22),
        s: wp.array(dtype=wp.vec2),
        v: wp.array(dtype=wp.mat22),
    ):
        i = wp.tid()
        uu = wp.mat22()
        ss = wp.vec2()
        vv = wp.mat22()
        wp.svd2(a[i], uu, ss, vv)
        u[i] = uu
        s[i] = ss
        v[i] = vv

    @wp.kernel
    def polar(a: wp.array(dtype=wp.mat33), r: wp.array(dtype=wp.mat33)):
        i = wp.tid()
        uu = wp.mat33()
        ss = wp.vec3()
        vv = wp.mat33()
        wp.svd3(a[i], uu, ss, vv)
        rr = uu * wp.transpose(vv)
        if wp.determinant(rr) < 0.0:
            uu = wp.mat33(
                uu[0, 0],
                uu[0, 1],
                -uu[0, 2],
                uu[1, 0],
                uu[1, 1],
                -uu[1, 2],
                uu[2, 0],
                uu[2, 1],
                -uu[2, 2],
            )
            rr = uu * wp.transpose(vv)
        r[i] = rr

    rng = np.random.default_rng(0)
    for n, kernel, mat, vec in ((3, svd3, wp.mat33, wp.vec3), (2, svd2, wp.mat22, wp.vec2)):
        a = rng.standard_normal((count, n, n)).astype(np.float32)
        args = [
            wp.array(a, dtype=mat, device="cpu"),
            wp.zeros(count, dtype=mat, device="cpu"),
            wp.zeros(count, dtype=vec, device="cpu"),
            wp.zeros(count, dtype=mat, device="cpu"),
        ]

        def go(kernel=kernel, args=args):
            wp.launch(kernel, dim=count, inputs=args, device="cpu")
            wp.synchronize()

        t = timed(go)
        u, s, v = (x.numpy() for x in args[1:])
        print(f"{n}x{n}_float32 {t / count * 1e9:.1f} {reconstruction(a, u, s, v):.2e}")
    a = rng.standard_normal((count, 3, 3)).astype(np.float32)
    args = [
        wp.array(a, dtype=wp.mat33, device="cpu"),
        wp.zeros(count, dtype=wp.mat33, device="cpu"),
    ]

    def go_polar():
        wp.launch(polar, dim=count, inputs=args, device="cpu")
        wp.synchronize()

    t = timed(go_polar)
    print(f"3x3_polar_float32 {t / count * 1e9:.1f} {polar_error(a, args[1].numpy()):.2e}")


def run_taichi(count: int, threads: int) -> None:
    import taichi as ti

    ti.init(arch=ti.cpu, cpu_max_num_threads=threads, log_level=ti.ERROR)
    rng = np.random.default_rng(0)

    def svd3_kernel(dtype):
        mat3 = ti.types.matrix(3, 3, dtype)

        @ti.kernel
        def svd3(
            a: ti.types.ndarray(dtype=mat3),
            u: ti.types.ndarray(dtype=mat3),
            s: ti.types.ndarray(dtype=mat3),
            v: ti.types.ndarray(dtype=mat3),
        ):
            for i in a:
                uu, ss, vv = ti.svd(a[i], dtype)
                u[i] = uu
                s[i] = ss
                v[i] = vv

        return svd3

    for dtype, name in ((ti.f32, "float32"), (ti.f64, "float64")):
        svd3 = svd3_kernel(dtype)
        a = rng.standard_normal((count, 3, 3)).astype(name)
        u, s, v = np.zeros_like(a), np.zeros_like(a), np.zeros_like(a)
        t = timed(lambda a=a, u=u, s=s, v=v, k=svd3: (k(a, u, s, v), ti.sync()))
        sv = np.diagonal(s, axis1=-2, axis2=-1)
        print(f"3x3_{name} {t / count * 1e9:.1f} {reconstruction(a, u, sv, v):.2e}")
    mat2 = ti.types.matrix(2, 2, ti.f32)

    @ti.kernel
    def svd2(
        a: ti.types.ndarray(dtype=mat2),
        u: ti.types.ndarray(dtype=mat2),
        s: ti.types.ndarray(dtype=mat2),
        v: ti.types.ndarray(dtype=mat2),
    ):
        for i in a:
            uu, ss, vv = ti.svd(a[i], ti.f32)
            u[i] = uu
            s[i] = ss
            v[i] = vv

    a = rng.standard_normal((count, 2, 2)).astype(np.float32)
    u, s, v = np.zeros_like(a), np.zeros_like(a), np.zeros_like(a)
    t = timed(lambda: (svd2(a, u, s, v), ti.sync()))
    sv = np.diagonal(s, axis1=-2, axis2=-1)
    print(f"2x2_float32 {t / count * 1e9:.1f} {reconstruction(a, u, sv, v):.2e}")
    mat3 = ti.types.matrix(3, 3, ti.f32)

    @ti.kernel
    def polar(a: ti.types.ndarray(dtype=mat3), r: ti.types.ndarray(dtype=mat3)):
        for i in a:
            rr, _ = ti.polar_decompose(a[i], ti.f32)
            r[i] = rr

    a = rng.standard_normal((count, 3, 3)).astype(np.float32)
    r = np.zeros_like(a)
    t = timed(lambda: (polar(a, r), ti.sync()))
    print(f"3x3_polar_float32 {t / count * 1e9:.1f} {polar_error(a, r):.2e}")


if __name__ == "__main__":
    which, count, threads = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
    run_warp(count) if which == "warp" else run_taichi(count, threads)
