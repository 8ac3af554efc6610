"""shapematch side by side with its peers, every figure from this one run.

Per work item: ns per item of each library that is installed (numpy, scipy loops, Eigen
built here from Debian's ``libeigen3-dev``, taichi and warp on CPU, ``rmsd``, MDAnalysis'
QCP), its ratio to shapematch, and its worst error on the batch; for shapematch also the ratio
to the memory floor (bytes read and written at the copy rate measured here on all threads)
and to Eigen. Errors: SVD, worst ‖U diag(s) Vᵀ − A‖_F/‖A‖_F; polar, worst ‖R − R₆₄‖_F against
a float64 LAPACK reference; alignment, worst ‖R − R_true‖_F on exact rotated copies.
Peers that loop in Python run on a sample (``--sample``) and are reported per item.
The decompositions are timed as the compiled peers are, writing into output buffers made
(and touched) beforehand, with ``out=``; the row "fresh outputs" is the plain call, which
also pays for the operating system handing out and zeroing new memory.

Run: ``make bench`` (installs the Python peers first) or, from ``benchmarks/``,
``python bench_peers.py [--count N] [--pairs P] [--sample S]``.
"""

from __future__ import annotations

import argparse
import importlib.util
import os
import shutil
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
from bench_align import numpy_kabsch, numpy_kabsch_batched, per_call
from bench_svd import best_time, blas_info, cpu_model, worst_reconstruction

import shapematch as sm

HERE = Path(__file__).resolve().parent
EIGEN = Path("/usr/include/eigen3")
NAN = float("nan")


def copy_rate(threads: int) -> float:
    """Bytes per second read plus written by ``threads`` threads copying 256 MB."""
    src = np.ones(32 * 2**20)
    dst = np.empty_like(src)
    parts = np.array_split(np.arange(src.size), threads)

    def copy(ix):
        np.copyto(dst[ix[0] : ix[-1] + 1], src[ix[0] : ix[-1] + 1])

    best = float("inf")
    for _ in range(5):
        workers = [threading.Thread(target=copy, args=(ix,)) for ix in parts]
        t0 = time.perf_counter()
        for w in workers:
            w.start()
        for w in workers:
            w.join()
        best = min(best, time.perf_counter() - t0)
    return 2 * src.nbytes / best


def polar_reference(a: np.ndarray) -> np.ndarray:
    u, _, vh = np.linalg.svd(a.astype(np.float64))
    u[..., :, -1] *= np.sign(np.linalg.det(u @ vh))[..., None]
    return u @ vh


def polar_error(a: np.ndarray, r: np.ndarray) -> float:
    err = np.linalg.norm(r.astype(np.float64) - polar_reference(a), axis=(-2, -1))
    return float(np.max(np.where(np.isfinite(err), err, np.inf)))


def run_lines(
    name: str, cmd: list[str], env: dict[str, str] | None = None
) -> dict[str, tuple[float, float]]:
    """``case ns err`` lines printed by the peer program ``name``."""
    try:
        out = subprocess.run(
            cmd, capture_output=True, text=True, env=env, check=True, timeout=1200
        ).stdout
    except (subprocess.CalledProcessError, subprocess.TimeoutExpired, OSError) as e:
        print(f"  ({name}: failed, {type(e).__name__})")
        return {}
    results = {}
    for line in out.splitlines():
        case, *values = line.split()
        try:
            results[case] = (float(values[0]), float(values[1]))
        except (IndexError, ValueError):
            pass  # a banner line of the peer's runtime
    return results


def eigen_results(count: int) -> dict[str, tuple[float, float]]:
    if not (EIGEN / "Eigen").exists() or shutil.which("g++") is None:
        print("  (Eigen: skipped, needs g++ and libeigen3-dev)")
        return {}
    exe = HERE / "results" / "eigen_svd"
    exe.parent.mkdir(exist_ok=True)
    src = HERE / "peers" / "eigen_svd.cpp"
    if not exe.exists() or exe.stat().st_mtime < src.stat().st_mtime:
        flags = ["-O3", "-march=native", "-fopenmp", "-DNDEBUG", f"-I{EIGEN}"]
        subprocess.run(["g++", *flags, str(src), "-o", str(exe)], check=True)
    env = {**os.environ, "OMP_NUM_THREADS": str(sm.num_threads())}
    return run_lines("Eigen", [str(exe), str(count)], env)


def framework_results(which: str, count: int) -> dict[str, tuple[float, float]]:
    if importlib.util.find_spec(which) is None:
        print(f"  ({which}: not installed)")
        return {}
    script = HERE / "peers" / "gpu_frameworks.py"
    return run_lines(which, [sys.executable, str(script), which, str(count), str(sm.num_threads())])


def loop_per_item(f, items: list) -> float:
    t0 = time.perf_counter()
    for x in items:
        f(*x)
    return (time.perf_counter() - t0) / len(items) * 1e9


def svd_cases(count: int, rng) -> dict[str, dict[str, tuple[float, float]]]:
    rows: dict[str, dict[str, tuple[float, float]]] = {}
    for n, dtype in ((3, np.float32), (3, np.float64), (2, np.float32)):
        a = rng.standard_normal((count, n, n)).astype(dtype)
        name = f"{n}x{n}_{np.dtype(dtype).name}"
        err = worst_reconstruction(a, *sm.svd(a))
        out = (np.empty_like(a), np.empty(a.shape[:-1], dtype), np.empty_like(a))
        t = best_time(lambda a=a, out=out: sm.svd(a, out=out), 10) / count * 1e9
        fresh = best_time(lambda a=a: sm.svd(a), 10) / count * 1e9
        rows[name] = {"shapematch": (t, err), "shapematch, fresh outputs": (fresh, err)}
        t0 = time.perf_counter()
        res = np.linalg.svd(a)
        rows[name]["numpy"] = (
            (time.perf_counter() - t0) / count * 1e9,
            worst_reconstruction(a, *res),
        )
    a = rng.standard_normal((count, 3, 3)).astype(np.float32)
    err = polar_error(a, sm.polar(a).rotation)
    out = (np.empty_like(a), np.empty_like(a))
    t = best_time(lambda: sm.polar(a, out=out), 10) / count * 1e9
    fresh = best_time(lambda: sm.polar(a), 10) / count * 1e9
    polar = {"shapematch": (t, err), "shapematch, fresh outputs": (fresh, err)}
    t0 = time.perf_counter()
    u, _, vh = np.linalg.svd(a)
    u[..., :, -1] *= np.sign(np.linalg.det(u @ vh))[..., None]
    r = u @ vh
    polar["numpy"] = ((time.perf_counter() - t0) / count * 1e9, polar_error(a, r))
    try:
        from scipy.linalg import polar as scipy_polar

        sample = [(m,) for m in a[:2000]]
        t = loop_per_item(scipy_polar, sample)
        got = np.array([scipy_polar(m)[0] for (m,) in sample])
        # scipy returns the nearest orthogonal factor, improper where det A < 0: compared
        # with the float64 U Vᵀ without the sign fix.
        u, _, vh = np.linalg.svd(a[:2000].astype(np.float64))
        e = np.linalg.norm(got - u @ vh, axis=(-2, -1)).max()
        polar["scipy loop (det ±1)"] = (t, float(e))
    except ImportError:
        pass
    rows["3x3_polar_float32"] = polar
    return rows


def rotations(k: int, rng) -> np.ndarray:
    return sm.polar(rng.standard_normal((k, 3, 3))).rotation


def align_cases(pairs: int, sample: int, rng) -> dict[str, dict[str, tuple[float, float]]]:
    src = rng.standard_normal((pairs, 100, 3))
    rot = rotations(pairs, rng)
    dst = src @ np.swapaxes(rot, 1, 2) + rng.standard_normal((pairs, 1, 3))

    def err(r):
        return float(np.max(np.linalg.norm(r - rot[: len(r)], axis=(-2, -1))))

    batch = {}
    t = best_time(lambda: sm.align(src, dst), 20) / pairs * 1e9
    batch["shapematch"] = (t, err(sm.align(src, dst).rotation))
    t = best_time(lambda: numpy_kabsch_batched(src, dst), 1) / pairs * 1e9
    batch["numpy batched"] = (t, err(numpy_kabsch_batched(src, dst)))
    one = {}
    s0, d0 = src[0], dst[0]
    one["shapematch"] = (
        per_call(lambda: sm.align(s0, d0), 20_000) * 1e9,
        err(sm.align(s0, d0).rotation[None]),
    )
    one["numpy"] = (
        per_call(lambda: numpy_kabsch(s0, d0), 2_000) * 1e9,
        err(numpy_kabsch(s0, d0)[None]),
    )
    items = [(src[i], dst[i]) for i in range(sample)]
    try:
        from scipy.spatial.transform import Rotation

        def scipy_fit(s, d):
            return Rotation.align_vectors(d - d.mean(0), s - s.mean(0))[0].as_matrix()

        t = loop_per_item(scipy_fit, items)
        e = err(np.array([scipy_fit(*x) for x in items]))
        batch["scipy loop"] = one["scipy"] = (t, e)
    except ImportError:
        pass
    try:
        import rmsd

        def rmsd_fit(s, d):
            return rmsd.kabsch(s - s.mean(0), d - d.mean(0)).T

        t = loop_per_item(rmsd_fit, items)
        batch["rmsd loop"] = one["rmsd"] = (t, err(np.array([rmsd_fit(*x) for x in items])))
    except ImportError:
        pass
    try:
        from MDAnalysis.lib import qcprot

        def qcp_fit(s, d):
            r = np.empty(9)
            # QCP superposes its first argument onto its second, columns as coordinates.
            qcprot.CalcRMSDRotationalMatrix(d - d.mean(0), s - s.mean(0), len(s), r, None)
            # Its matrix acts on row vectors (positions @ R), so ours is the transpose.
            return r.reshape(3, 3).T

        t = loop_per_item(qcp_fit, items)
        batch["MDAnalysis QCP loop"] = one["MDAnalysis QCP"] = (
            t,
            err(np.array([qcp_fit(*x) for x in items])),
        )
    except ImportError:
        pass
    return {"align_float64": batch, "align_one_call": one}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--count", type=int, default=1_000_000)
    parser.add_argument("--pairs", type=int, default=10_000)
    parser.add_argument("--sample", type=int, default=1_000)
    args = parser.parse_args()
    threads = sm.num_threads()
    rate = copy_rate(threads)
    print(f"CPU: {cpu_model()} ({os.cpu_count()} logical cores)")
    print(f"shapematch {sm.__version__}: {sm.simd_level()} kernels on {threads} threads")
    print(f"NumPy {np.__version__}, BLAS: {blas_info()}")
    print(f"memory copy rate, {threads} threads: {rate / 1e9:.1f} GB/s read + written")
    print(f"{args.count:,} items per SVD case; {args.pairs:,} pairs x 100 points for alignment\n")

    rng = np.random.default_rng(0)
    # Everything timed in this process first: the peers' processes free gigabytes when they
    # exit, and the kernel's reclaim afterwards took a core for seconds (measured 310-360
    # instead of 260-280 ns per aligned pair right after them).
    table = svd_cases(args.count, rng)
    table.update(align_cases(args.pairs, args.sample, rng))
    peers = {
        "Eigen": eigen_results(args.count),
        "taichi": framework_results("taichi", args.count),
        "warp (1 thread)": framework_results("warp", args.count),
    }
    for name, results in peers.items():
        for case, value in results.items():
            if case in table:
                table[case][name] = value

    # Bytes read and written per item: the memory floor at the measured copy rate.
    bytes_per_item = {
        "3x3_float32": (9 + 21) * 4,
        "3x3_float64": (9 + 21) * 8,
        "2x2_float32": (4 + 10) * 4,
        "3x3_polar_float32": (9 + 18) * 4,
        "align_float64": 2 * 300 * 8 + 14 * 8,
        "align_one_call": 2 * 300 * 8 + 14 * 8,
    }
    for case, results in table.items():
        t_sm, e_sm = results["shapematch"]
        floor = bytes_per_item[case] / rate * 1e9
        t_eigen = results.get("Eigen", (NAN, NAN))[0]
        print(
            f"{case}: shapematch {t_sm:,.1f} ns (error {e_sm:.1e}); floor {floor:.1f} ns, "
            f"{t_sm / floor:.1f}x the floor; Eigen/shapematch {t_eigen / t_sm:.1f}x"
        )
        for name, (t, e) in results.items():
            if name != "shapematch":
                print(f"    {name:<22}{t:>12,.1f} ns  {t / t_sm:8.1f}x   error {e:.1e}")
    print("\nratios: peer time / shapematch time (higher is slower than shapematch)")


if __name__ == "__main__":
    main()
