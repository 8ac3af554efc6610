"""shapematch.torch against roma and a torch.linalg.svd Kabsch, forward + backward, in one run.

CPU tensors, float32, ``--threads`` threads for torch and shapematch alike. Workloads:

- the RMSD's forward and backward over 10⁵ pairs × 100 points (``smt.rmsd``; roma's
  ``rigid_points_registration`` then the RMSD of the moved points; the Kabsch with
  ``torch.linalg.svd`` as PyTorch3D's ``corresponding_points_alignment`` writes it);
- 10⁴ frames × 1,000 atoms against one reference, against the floor of one read of the
  frames and one write of their gradient: a ``clone`` (fresh memory from torch's allocator,
  4 KiB pages), and a copy into fresh memory from NumPy's (huge pages, which the gradient
  uses);
- one call on 100 points, forward + backward, against a no-op ``custom_op`` of the same
  signature as ``smt.rmsd`` (source, target, optional weights, two flags) called the same way;
- 10⁶ 3×3 polar decompositions with their backward, against roma's ``special_procrustes``
  (``method="auto"`` and ``"svd"``).

Each row is the median of ``--rounds`` rounds, the peers alternating within each round.
Run: ``python benchmarks/bench_torch.py [--threads 2] [--rounds 5]``.
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections.abc import Callable

import numpy as np
import torch

import shapematch as sm
import shapematch.torch as smt


def kabsch_rmsd(x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
    """The RMSD after a Kabsch fit with torch.linalg.svd, as PyTorch3D writes it."""
    xc = x - x.mean(-2, keepdim=True)
    yc = y - y.mean(-2, keepdim=True)
    u, _, vh = torch.linalg.svd(xc.mT @ yc)
    fix = torch.ones_like(u[..., 0])
    fix[..., -1] = torch.sign(torch.linalg.det(u @ vh))
    r = (u * fix[..., None, :]) @ vh  # rows: x @ r
    return ((xc @ r - yc).square().sum((-1, -2)) / x.shape[-2]).sqrt()


def roma_rmsd(x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
    import roma

    r, t = roma.rigid_points_registration(x, y)
    moved = x @ r.mT + t[..., None, :]
    return ((moved - y).square().sum((-1, -2)) / x.shape[-2]).sqrt()


@torch.library.custom_op("shapematch_bench::noop", mutates_args=())
def noop(
    source: torch.Tensor,
    target: torch.Tensor,
    weights: torch.Tensor | None = None,
    scale: bool = False,
    reflection: bool = False,
) -> torch.Tensor:
    """``smt.rmsd``'s signature, doing nothing."""
    return source.new_zeros(source.shape[:-2])


noop.register_fake(
    lambda source, target, weights, scale, reflection: source.new_empty(source.shape[:-2])
)
noop.register_autograd(
    lambda ctx, g: (torch.zeros_like(ctx.saved_tensors[0]), None, None, None, None),
    setup_context=lambda ctx, inputs, output: ctx.save_for_backward(inputs[0]),
)


def forward_backward(f: Callable[[torch.Tensor, torch.Tensor], torch.Tensor], y: torch.Tensor):
    def run(x: torch.Tensor) -> None:
        x = x.detach().requires_grad_()
        f(x, y).sum().backward()

    return run


def timed(run: Callable[[torch.Tensor], None], x: torch.Tensor, repeat: int) -> float:
    start = time.perf_counter()
    for _ in range(repeat):
        run(x)
    return (time.perf_counter() - start) / repeat


def table(title: str, rows: dict[str, Callable[[], float]], rounds: int, unit: str) -> None:
    """The median over ``rounds`` rounds of each row, the rows alternating, and the ratio to
    the first."""
    times: dict[str, list[float]] = {k: [] for k in rows}
    for i in range(rounds):
        order = list(rows) if i % 2 == 0 else list(rows)[::-1]
        for k in order:
            times[k].append(rows[k]())
    print(f"\n{title}")
    first = statistics.median(times[next(iter(rows))])
    scale = {"ms": 1e3, "µs": 1e6}[unit]
    for k, ts in times.items():
        m = statistics.median(ts)
        print(f"  {k:<34} {m * scale:10.2f} {unit}   {m / first:6.2f}x the first row")


def pairs_workload(pairs: int, rounds: int, g: torch.Generator) -> None:
    x = torch.randn(pairs, 100, 3, generator=g)
    y = x + 0.1 * torch.randn(x.shape, generator=g)
    peers = {
        "shapematch.torch.rmsd": smt.rmsd,
        "torch.linalg.svd Kabsch (PyTorch3D)": kabsch_rmsd,
    }
    try:
        import roma

        del roma
        peers["roma.rigid_points_registration"] = roma_rmsd
    except ImportError:
        print("(roma not installed)")
    rows = {k: (lambda f=f: timed(forward_backward(f, y), x, 1)) for k, f in peers.items()}
    table(f"RMSD forward + backward, {pairs:,} pairs × 100 points", rows, rounds, "ms")


def frames_workload(rounds: int, g: torch.Generator) -> None:
    frames = torch.randn(10_000, 1_000, 3, generator=g)
    ref = frames[0] + 0.1 * torch.randn(1_000, 3, generator=g)

    def into_numpy_memory(f: torch.Tensor) -> None:
        torch.from_numpy(np.empty(tuple(f.shape), np.float32)).copy_(f)

    rows = {
        "shapematch.torch.rmsd": lambda: timed(forward_backward(smt.rmsd, ref), frames, 1),
        "floor: clone (torch's allocator)": lambda: timed(lambda f: f.clone(), frames, 1),
        "floor: copy into NumPy's (huge pages)": lambda: timed(into_numpy_memory, frames, 1),
    }
    table("10,000 frames × 1,000 atoms against one reference", rows, rounds, "ms")


def one_call_workload(rounds: int, g: torch.Generator) -> None:
    x = torch.randn(100, 3, generator=g)
    y = x + 0.1 * torch.randn(100, 3, generator=g)
    rows = {
        "shapematch.torch.rmsd": lambda: timed(forward_backward(smt.rmsd, y), x, 200),
        "no-op custom_op": lambda: timed(forward_backward(noop, y), x, 200),
    }
    table("One call, 100 points, forward + backward", rows, rounds, "µs")


def polar_workload(rounds: int, g: torch.Generator) -> None:
    a = torch.randn(1_000_000, 3, 3, generator=g)

    def ours(m: torch.Tensor) -> None:
        smt.polar(m.detach().requires_grad_())[0].sum().backward()

    rows = {"shapematch.torch.polar": lambda: timed(ours, a, 1)}
    try:
        import roma

        def peer(method: str) -> Callable[[torch.Tensor], None]:
            def run(m: torch.Tensor) -> None:
                roma.special_procrustes(m.detach().requires_grad_(), method=method).sum().backward()

            return run

        for method in ("auto", "svd"):
            run = peer(method)
            rows[f"roma.special_procrustes {method}"] = lambda run=run: timed(run, a, 1)
    except ImportError:
        pass
    table("10⁶ 3×3 polar decompositions, forward + backward", rows, rounds, "ms")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--pairs", type=int, default=100_000)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    sm.set_num_threads(args.threads)
    g = torch.Generator().manual_seed(0)
    print(f"torch {torch.__version__}, {args.threads} threads, float32, CPU")
    pairs_workload(args.pairs, args.rounds, g)
    frames_workload(args.rounds, g)
    one_call_workload(args.rounds, g)
    polar_workload(args.rounds, g)


if __name__ == "__main__":
    main()
