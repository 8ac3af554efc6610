"""Peak memory of one batched call on 10⁷ items: inputs + outputs + bounded scratch?

Runs ``shapematch.svd`` on N random float32 3x3 matrices in a fresh process and reports the
peak resident set (``ru_maxrss``) against the bytes of the input and the outputs.
Run: ``python benchmarks/bench_memory.py [--count N]``.
"""

from __future__ import annotations

import argparse
import resource
import time

import numpy as np

import shapematch as sm


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--count", type=int, default=10_000_000)
    args = parser.parse_args()
    base = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
    a = np.empty((args.count, 3, 3), dtype=np.float32)
    rng = np.random.default_rng(0)
    step = 1_000_000
    for i in range(0, args.count, step):  # fill without a float64 temporary of the whole batch
        a[i : i + step] = rng.standard_normal((min(step, args.count - i), 3, 3), dtype=np.float32)
    t0 = time.perf_counter()
    u, s, vh = sm.svd(a)
    t = time.perf_counter() - t0
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
    inp = a.nbytes
    out = u.nbytes + s.nbytes + vh.nbytes
    print(f"{args.count:,} float32 3x3 SVDs in {t:.2f} s ({t / args.count * 1e9:.1f} ns each)")
    print(f"input {inp / 1e6:,.0f} MB + outputs {out / 1e6:,.0f} MB = {(inp + out) / 1e6:,.0f} MB")
    print(
        f"peak RSS {peak / 1e6:,.0f} MB (process before the batch: {base / 1e6:,.0f} MB); "
        f"beyond inputs + outputs + start: {(peak - base - inp - out) / 1e6:,.0f} MB"
    )


if __name__ == "__main__":
    main()
