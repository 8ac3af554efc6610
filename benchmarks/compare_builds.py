"""Two builds of shapematch side by side in one run: is a change faster or slower?

Each build is a folder holding a ``shapematch`` package with its compiled ``_core`` (for
example ``python/`` of a checkout after ``maturin develop``, or a copy of it taken before a
change). The timings of ``bench_align.py`` — one ``align`` and one ``rmsd`` call on a
100-point 3D pair from Python, and a batch of 10⁴ pairs per pair on one thread — run in
fresh interpreters, alternating between the builds round after round, so that both see the
same machine state; the best of all rounds is reported with the ratio. Run:
``python benchmarks/compare_builds.py BEFORE_DIR AFTER_DIR [--rounds N]``.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys

PROBE = """
import json, timeit
import numpy as np
import shapematch as sm
rng = np.random.default_rng(0)
src = rng.standard_normal((100, 3))
rot = sm.polar(rng.standard_normal((3, 3))).rotation
dst = src @ rot.T + 1 + 0.01 * rng.standard_normal((100, 3))
batch_s, batch_t = rng.standard_normal((2, 10_000, 100, 3))
sm.set_num_threads(1)
best = lambda f, n, r: min(timeit.repeat(f, number=n, repeat=r)) / n
print(json.dumps({
    "align, one pair (ns)": 1e9 * best(lambda: sm.align(src, dst), 5000, 7),
    "rmsd, one pair (ns)": 1e9 * best(lambda: sm.rmsd(src, dst), 5000, 7),
    "align, batch of 10^4, per pair, 1 thread (ns)":
        1e9 * best(lambda: sm.align(batch_s, batch_t), 2, 5) / 1e4,
}))
"""


def run(build: str) -> dict[str, float]:
    env = {**os.environ, "PYTHONPATH": build}
    out = subprocess.run(
        [sys.executable, "-c", PROBE], env=env, capture_output=True, text=True, check=True
    )
    return json.loads(out.stdout)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("before")
    parser.add_argument("after")
    parser.add_argument("--rounds", type=int, default=5)
    args = parser.parse_args()
    best: dict[str, dict[str, float]] = {"before": {}, "after": {}}
    for _ in range(args.rounds):
        for name, build in (("before", args.before), ("after", args.after)):
            for key, value in run(build).items():
                best[name][key] = min(value, best[name].get(key, float("inf")))
    print("| case | before | after | after / before |\n|---|---:|---:|---:|")
    for key, before in best["before"].items():
        after = best["after"][key]
        print(f"| {key} | {before:.0f} | {after:.0f} | {after / before:.3f} |")


if __name__ == "__main__":
    main()
