"""Two builds of shapematch side by side in one run: is a change faster or slower?

Each build is a folder holding a ``shapematch`` package with its compiled ``_core`` (for
example ``python/`` of a checkout after ``maturin develop``, or a copy of it taken before a
change). One probe times, on one thread: one ``align`` and one ``rmsd`` call on a 100-point
3D pair from Python; a batch of 10⁴ such pairs (per pair); the frames path (``rmsd`` and
``align`` of 2,000 float32 frames of 500 atoms against one reference, per frame); the
all-vs-all RMSD matrix of 400 float32 frames of 300 atoms (per pair); and the batched
``svd`` of 10⁵ 3×3 matrices in float32 and float64 (per matrix). The probe runs in fresh
interpreters, alternating between the builds round after round (and which goes first), so
that both see the same machine state (pinning both to one core, ``taskset -c 1``, steadies
them further); times are the process's CPU time, best of the probe's repeats; each round's
ratio after / before is taken, and the median over the rounds reported with each build's
median time. Run:
``python benchmarks/compare_builds.py BEFORE_DIR AFTER_DIR [--rounds N] [--simd LEVEL]``
(``--simd`` sets ``SHAPEMATCH_SIMD`` for both builds).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys

PROBE = """
import json, time, timeit
import numpy as np
import shapematch as sm
rng = np.random.default_rng(0)
src = rng.standard_normal((100, 3))
rot = sm.polar(rng.standard_normal((3, 3))).rotation
dst = src @ rot.T + 1 + 0.01 * rng.standard_normal((100, 3))
batch_s, batch_t = rng.standard_normal((2, 10_000, 100, 3))
ref = rng.standard_normal((500, 3)).astype(np.float32)
frames = (ref + 0.3 * rng.standard_normal((2_000, 500, 3))).astype(np.float32)
pairs = rng.standard_normal((300, 3)) + 0.3 * rng.standard_normal((400, 300, 3))
pairs = pairs.astype(np.float32)
m64 = rng.standard_normal((100_000, 3, 3))
m32 = m64.astype(np.float32)
sm.set_num_threads(1)
# CPU time of the process (the caller waits asleep while the pool's one thread works), which
# another tenant's load perturbs less than the wall clock.
clock = time.process_time
best = lambda f, n, r: min(timeit.repeat(f, number=n, repeat=r, timer=clock)) / n
print(json.dumps({
    "align, one pair (ns)": 1e9 * best(lambda: sm.align(src, dst), 5000, 7),
    "rmsd, one pair (ns)": 1e9 * best(lambda: sm.rmsd(src, dst), 5000, 7),
    "align, batch of 10^4, per pair (ns)":
        1e9 * best(lambda: sm.align(batch_s, batch_t), 2, 5) / 1e4,
    "rmsd, 2,000 float32 frames x 500 atoms, per frame (ns)":
        1e9 * best(lambda: sm.rmsd(frames, ref), 2, 5) / 2e3,
    "align, the same frames, per frame (ns)":
        1e9 * best(lambda: sm.align(frames, ref), 2, 5) / 2e3,
    "rmsd_matrix, 400 float32 frames x 300 atoms, per pair (ns)":
        1e9 * best(lambda: sm.rmsd_matrix(pairs), 1, 3) / (400 * 399 / 2),
    "svd, 10^5 float32 3x3, per matrix (ns)": 1e9 * best(lambda: sm.svd(m32), 2, 5) / 1e5,
    "svd, 10^5 float64 3x3, per matrix (ns)": 1e9 * best(lambda: sm.svd(m64), 2, 5) / 1e5,
}))
"""


def run(build: str, simd: str | None) -> dict[str, float]:
    env = {**os.environ, "PYTHONPATH": build}
    if simd:
        env["SHAPEMATCH_SIMD"] = simd
    out = subprocess.run(
        [sys.executable, "-c", PROBE], env=env, capture_output=True, text=True, check=True
    )
    return json.loads(out.stdout)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("before")
    parser.add_argument("after")
    parser.add_argument("--rounds", type=int, default=7)
    parser.add_argument("--simd", choices=["baseline", "avx2"], default=None)
    args = parser.parse_args()
    times: dict[str, dict[str, list[float]]] = {"before": {}, "after": {}}
    ratios: dict[str, list[float]] = {}
    builds = [("before", args.before), ("after", args.after)]
    for k in range(args.rounds):
        # Each build goes first in every other round, so neither always follows the other.
        order = builds if k % 2 == 0 else builds[::-1]
        round_ = {name: run(build, args.simd) for name, build in order}
        for key, before in round_["before"].items():
            after = round_["after"][key]
            times["before"].setdefault(key, []).append(before)
            times["after"].setdefault(key, []).append(after)
            ratios.setdefault(key, []).append(after / before)
    print(f"{args.rounds} alternated rounds; medians")
    print("| case | before | after | after / before |\n|---|---:|---:|---:|")
    for key, r in ratios.items():
        b, a = (statistics.median(times[n][key]) for n in ("before", "after"))
        print(f"| {key} | {b:,.0f} | {a:,.0f} | {statistics.median(r):.3f} |")


if __name__ == "__main__":
    main()
