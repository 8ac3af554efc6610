"""The operators ``shapematch::align``, ``shapematch::rmsd``, ``shapematch::polar``,
``shapematch::svd`` and ``shapematch::eigh``, registered with ``torch.library`` (fake tensors
for ``torch.compile``, autograd by ``derivations/gradients.md``).

CPU tensors run the Rust core (the arrays are the tensors' own memory, the GIL released);
other devices run ``_kernels.py``'s batched torch operations. The inputs arrive validated and
in one dtype, float32 or float64, with their shapes checked and their batch shapes as the
caller's; the values are checked here (the core checks its own), where ``torch.compile``
leaves data-dependent checks to run time.
"""

# No `from __future__ import annotations`: torch.library reads the schema from the
# annotations themselves.
import math
from typing import Optional

import numpy as np
import torch
from torch import Tensor

import shapematch as sm
from shapematch import _core
from shapematch.torch import _checks, _kernels

Six = tuple[Tensor, Tensor, Tensor, Tensor, Tensor, Tensor]


def _array(t: Tensor) -> np.ndarray:
    return t.detach().numpy()


def uses_core(t: Tensor) -> bool:
    """Whether ``t`` goes to the Rust core (CPU tensors; the tests also run the other path
    on CPU tensors by replacing this)."""
    return t.device.type == "cpu"


def _forward(
    source: Tensor, target: Tensor, weights: Optional[Tensor], scale: bool, reflection: bool
) -> Six:
    """rotation, translation, scale, rmsd, rank, degenerate."""
    if not uses_core(source):
        _checks.pair_values(source, target, weights)
        return _kernels.align(source, target, weights, scale, reflection)
    r, t, c, e, k = (
        torch.from_numpy(np.asarray(a))
        for a in _core_fit(source, target, weights, scale, reflection)
    )
    # The degenerate rule needs the signed singular values, which the core's align does not
    # return.
    return r, t, c, e, k, _core_degenerate(source, target, weights, reflection, tuple(e.shape))


def _core_fit(
    source: Tensor, target: Tensor, weights: Optional[Tensor], scale: bool, reflection: bool
) -> sm.Alignment:
    return sm.align(
        _array(source),
        _array(target),
        weights=None if weights is None else _array(weights),
        scale=scale,
        reflection=reflection,
    )


def _shapes(source: Tensor, target: Tensor, weights: Optional[Tensor]) -> tuple[int, ...]:
    shapes = [source.shape[:-2], target.shape[:-2]]
    if weights is not None:
        shapes.append(weights.shape[:-1])
    return tuple(torch.broadcast_shapes(*shapes))


@torch.library.custom_op("shapematch::align", mutates_args=())
def align_op(
    source: Tensor, target: Tensor, weights: Optional[Tensor], scale: bool, reflection: bool
) -> Six:
    """rotation, translation, scale, rmsd, rank, degenerate."""
    return _forward(source, target, weights, scale, reflection)


@align_op.register_fake
def _(source, target, weights, scale, reflection):  # type: ignore[no-untyped-def]
    b, d = _shapes(source, target, weights), source.shape[-1]
    new = source.new_empty
    return (
        new((*b, d, d)),
        new((*b, d)),
        new(b),
        new(b),
        new(b, dtype=torch.int64),
        new(b, dtype=torch.bool),
    )


@torch.library.custom_op("shapematch::rmsd", mutates_args=())
def rmsd_op(
    source: Tensor, target: Tensor, weights: Optional[Tensor], scale: bool, reflection: bool
) -> tuple[Tensor, Tensor]:
    """rmsd, and the linear part c R of the fit, which is all its gradient needs of it (no
    rotation derivative, so no singular values for the degenerate rule either)."""
    if not uses_core(source):
        r, _, c, e, _, _ = _forward(source, target, weights, scale, reflection)
        return e, c[..., None, None] * r
    fit = _core_fit(source, target, weights, scale, reflection)
    return torch.from_numpy(np.asarray(fit[3])), torch.from_numpy(fit[2][..., None, None] * fit[0])


@rmsd_op.register_fake
def _(source, target, weights, scale, reflection):  # type: ignore[no-untyped-def]
    b, d = _shapes(source, target, weights), source.shape[-1]
    return source.new_empty(b), source.new_empty((*b, d, d))


def _no_second_derivatives() -> None:
    if torch.is_grad_enabled():
        raise RuntimeError(
            "shapematch.torch provides first derivatives only: backward(create_graph=True) "
            "through it is not supported"
        )


def _summed(
    grads: tuple[Tensor, ...], inputs: tuple[Optional[Tensor], ...], needs: list[bool]
) -> list[Optional[Tensor]]:
    """Per-item float64 gradients summed over the batch where an input was broadcast, in the
    inputs' dtype; None for inputs that need none."""
    return [
        g.sum_to_size(x.shape).to(x.dtype) if x is not None and k else None
        for g, x, k in zip(grads, inputs, needs)
    ]


def _to_inputs(
    ctx: object, gx: Tensor, gy: Tensor, gw: Tensor
) -> tuple[Optional[Tensor], Optional[Tensor], Optional[Tensor], None, None]:
    inputs = tuple(ctx.saved_tensors[:3])  # type: ignore[attr-defined]
    needs = [bool(k) for k in ctx.needs_input_grad[:3]]  # type: ignore[attr-defined]
    return (*_summed((gx, gy, gw), inputs, needs), None, None)  # type: ignore[return-value]


def _setup(ctx, inputs, output):  # type: ignore[no-untyped-def]
    source, target, weights, scale, reflection = inputs
    ctx.save_for_backward(source, target, weights, *output[:4])
    ctx.scale, ctx.reflection = scale, reflection


def _align_backward(ctx, g_r, g_t, g_c, g_e, _g_rank, _g_degenerate):  # type: ignore[no-untyped-def]
    _no_second_derivatives()
    source, target, weights, r, _, c, e = ctx.saved_tensors
    inputs, grads = (source, target, weights), (g_r, g_t, g_c, g_e)
    eager = _eager(source, target)
    scaling = _kernels.rescaling(source, target, weights, check=eager)
    if scaling is not None:
        # R and c do not change when both sets are scaled by s (t and e scale with them) or
        # the weights by any factor: the gradient is the rescaled problem's, whose products
        # stay within float64's range, times the factors.
        s, sw, inputs = scaling
        e = e * s
        g_t = None if g_t is None else g_t / s[..., None]
        grads = (g_r, g_t, g_c, None if g_e is None else g_e / s)
    if uses_core(source) and eager:
        got = _core_align_gradient(ctx, inputs, r, c, e, grads)
    else:
        f = _kernels.fit(*inputs, ctx.reflection)
        got = list(
            _kernels.align_backward(
                f, inputs, r.double(), c.double(), e, grads, ctx.scale, source.dtype
            )
        )
    if scaling is not None:
        factors = (s[..., None, None], s[..., None, None], None if sw is None else sw[..., None])
        got = [g if g is None or k is None else g * k for g, k in zip(got, factors)]
    return _to_inputs(ctx, *got)


def _rmsd_backward(ctx, g_e, _g_m):  # type: ignore[no-untyped-def]
    _no_second_derivatives()
    source, target, weights, e, m = ctx.saved_tensors
    g_e = torch.zeros_like(e) if g_e is None else g_e
    needs = [bool(k) for k in ctx.needs_input_grad[:3]]
    needs[2] = needs[2] and weights is not None
    args = (needs, source, target, weights, m, e, g_e)
    grads = _rmsd_gradient(*args) if _eager(source, target) else rmsd_gradient_op(*args)
    return (*(g if k else None for g, k in zip(grads, needs)), None, None)


def _eager(*tensors: Tensor) -> bool:
    """Whether a backward runs eagerly on plain tensors, where it calls an operator's body
    directly: dispatching a ``custom_op`` costs about as much as the whole backward of a
    small call. Traced (``torch.compile``, fake or functional tensors), it calls the operator,
    which the tracer sees."""
    return not torch.compiler.is_compiling() and all(type(t) is Tensor for t in tensors)


def _rmsd_gradient(
    needs: list[bool],
    source: Tensor,
    target: Tensor,
    weights: Optional[Tensor],
    m: Tensor,
    e: Tensor,
    g_e: Tensor,
) -> tuple[Tensor, Tensor, Tensor]:
    if uses_core(source):
        got = _core_rmsd_gradient(needs, source, target, weights, m, e, g_e)
    else:
        per_item = _kernels.rmsd_gradient(source, target, weights, m, e, g_e)
        got = _summed(per_item, (source, target, weights), needs)
    return tuple(source.new_empty(0) if g is None else g for g in got)


#: ∂L/∂source, ∂L/∂target, ∂L/∂weights, each its input's shape (empty where not in
#: ``needs``): the operator that traced backward passes call.
rmsd_gradient_op = torch.library.custom_op("shapematch::rmsd_gradient", mutates_args=())(
    _rmsd_gradient
)


@rmsd_gradient_op.register_fake
def _(needs, source, target, weights, m, e, g_e):  # type: ignore[no-untyped-def]
    return tuple(
        torch.empty_like(x) if k and x is not None else source.new_empty(0)
        for x, k in zip((source, target, weights), needs)
    )


def _flat(x: Tensor, tail: int, batch: tuple[int, ...]) -> np.ndarray:
    """``x``'s array as ``(1 or B, *core)`` for the core, C-contiguous (its last ``tail`` axes
    are one item's): as it is where it is one for the whole batch or one per item, expanded
    where it broadcasts along some axes only."""
    a = _array(x)
    core = a.shape[a.ndim - tail :]
    if a.shape[: a.ndim - tail] != batch and a.size != math.prod(core):
        a = np.broadcast_to(a, (*batch, *core))
    return np.ascontiguousarray(a).reshape(-1, *core)


def _vector(x: Tensor, *core: int) -> np.ndarray:
    """``x``'s array as ``(B, *core)``, C-contiguous (an upstream gradient may be expanded)."""
    return np.ascontiguousarray(_array(x).reshape(-1, *core))


def _core_degenerate(
    source: Tensor, target: Tensor, weights: Optional[Tensor], reflection: bool, batch: tuple
) -> Tensor:
    """The degenerate rule from the core's moments (two-pass centroids, H in float64) and its
    signed SVD (σ̃, with the sign of det H on the last value)."""
    d = source.shape[-1]
    m = np.empty((math.prod(batch), 2 * d + d * d + 1))
    _core.pair_moments(
        _flat(source, 2, batch),
        _flat(target, 2, batch),
        None if weights is None else _flat(weights, 1, batch),
        m,
    )
    signed = sm.svd(m[:, 2 * d : 2 * d + d * d].reshape(-1, d, d), rotations=True).S
    s = np.abs(signed)
    gap = s[:, -1] if reflection else s[:, -2] + signed[:, -1]
    cut = _kernels.threshold(source.dtype, d) * s[:, 0]
    return torch.from_numpy((gap <= cut).reshape(batch))


def _core_rmsd_gradient(
    needs: list[bool],
    source: Tensor,
    target: Tensor,
    weights: Optional[Tensor],
    m: Tensor,
    e: Tensor,
    g_e: Tensor,
    align: Optional[np.ndarray] = None,
) -> list[Optional[Tensor]]:
    """The core's RMSD gradient from the fit's linear part ``m`` = c R (with ``align``'s
    rows, the whole alignment's), written straight into the gradients' memory. An input
    shared by the whole batch goes in once
    (the core sums its gradient over the items); one that broadcasts otherwise is expanded,
    and its gradient summed back. The reshaping is done on NumPy views (a fraction of torch's
    per-operation cost, which dominates a small call)."""
    batch = tuple(e.shape)
    d = source.shape[-1]
    inputs = (source, target) if weights is None else (source, target, weights)
    flats = [_flat(x, 1 if k == 2 else 2, batch) for k, x in enumerate(inputs)]
    grads = [np.empty(a.shape, a.dtype) if want else None for a, want in zip(flats, needs)]
    items = len(e_flat := _vector(e))
    _core.rmsd_gradient(
        flats[0],
        flats[1],
        flats[2] if weights is not None else None,
        _vector(m, d, d),
        e_flat,
        _vector(g_e),
        grad_source=grads[0],
        grad_target=grads[1],
        grad_weights=grads[2] if weights is not None else None,
        align=align,
    )
    out: list[Optional[Tensor]] = [None, None, None]
    for k, (g, x) in enumerate(zip(grads, inputs)):
        if g is None:
            continue
        if len(g) == items and x.shape[: len(batch)] != batch:  # expanded: sum back
            out[k] = torch.from_numpy(g.reshape(*batch, *g.shape[1:])).sum_to_size(x.shape)
        else:
            out[k] = torch.from_numpy(g.reshape(x.shape))
    return out


def _core_align_gradient(
    ctx: object,
    inputs: tuple[Tensor, Tensor, Optional[Tensor]],
    r: Tensor,
    c: Tensor,
    e: Tensor,
    grads: tuple[Optional[Tensor], ...],
) -> list[Optional[Tensor]]:
    """The alignment's backward on the core: each item's moments (``pair_moments``) and SVD,
    sections 2 and 3 per item (``_kernels.item_terms``, on ``(B, d, d)`` tensors), then one
    pass over the points (``rmsd_gradient`` with the items' terms); the gradients of
    ``inputs``, each of its shape."""
    source, target, weights = inputs
    batch, d = tuple(e.shape), source.shape[-1]
    items = e.numel()
    m = np.empty((items, 2 * d + d * d + 1))
    _core.pair_moments(
        _flat(source, 2, batch),
        _flat(target, 2, batch),
        None if weights is None else _flat(weights, 1, batch),
        m,
    )
    u, s, vh = (torch.from_numpy(a) for a in sm.svd(m[:, 2 * d : 2 * d + d * d].reshape(-1, d, d)))
    xc, yc = torch.from_numpy(m[:, :d]), torch.from_numpy(m[:, d : 2 * d])
    f = _kernels.item_fit(xc, yc, u, s, vh.mT, ctx.reflection)  # type: ignore[attr-defined]
    g_r, g_t, g_c, g_e = (
        None if g is None else g.reshape(items, *g.shape[len(batch) :]) for g in grads
    )
    sx = torch.from_numpy(m[:, -1])
    c64 = c.reshape(items).double()
    terms = _kernels.item_terms(f, sx, c64, (g_r, g_t, g_c), ctx.scale, source.dtype)  # type: ignore[attr-defined]
    rows = torch.cat([terms.h.reshape(items, -1), terms.gxc, terms.gyc, terms.kc[:, None]], 1)
    rows = rows.numpy()
    needs = [bool(k) for k in ctx.needs_input_grad[:3]]  # type: ignore[attr-defined]
    needs[2] = needs[2] and weights is not None
    upstream = torch.zeros_like(e) if g_e is None else g_e.reshape(batch)
    m = c[..., None, None] * r
    return _core_rmsd_gradient(needs, source, target, weights, m, e, upstream, rows)


align_op.register_autograd(_align_backward, setup_context=_setup)
rmsd_op.register_autograd(_rmsd_backward, setup_context=_setup)


@torch.library.custom_op("shapematch::polar", mutates_args=())
def polar_op(a: Tensor) -> tuple[Tensor, Tensor]:
    """rotation, stretch."""
    if not uses_core(a):
        return _kernels.polar(a)
    r, s = sm.polar(a.detach().numpy())
    return torch.from_numpy(r), torch.from_numpy(s)


@polar_op.register_fake
def _(a):  # type: ignore[no-untyped-def]
    return torch.empty_like(a), torch.empty_like(a)


def _polar_setup(ctx, inputs, output):  # type: ignore[no-untyped-def]
    ctx.save_for_backward(inputs[0])


def _polar_backward(ctx, g_r, g_s):  # type: ignore[no-untyped-def]
    _no_second_derivatives()
    (a,) = ctx.saved_tensors
    return polar_gradient_op(a, g_r, g_s)


@torch.library.custom_op("shapematch::polar_gradient", mutates_args=())
def polar_gradient_op(a: Tensor, g_r: Optional[Tensor], g_s: Optional[Tensor]) -> Tensor:
    """Ā from R̄ and S̄ (None for zero)."""
    if not uses_core(a):
        return _kernels.polar_backward(a, g_r, g_s).to(a.dtype)
    n = a.shape[-1]
    # From NumPy's allocator, which asks for transparent huge pages for large arrays: first
    # touching 100 MB of torch's 4 KiB pages costs several times the kernel that writes them.
    out = torch.from_numpy(np.empty(tuple(a.shape), _array(a).dtype))

    def flat(t: Tensor) -> np.ndarray:
        return t.detach().reshape(-1, n, n).contiguous().numpy()

    _core.polar_gradient(
        flat(a),
        None if g_r is None else flat(g_r),
        None if g_s is None else flat(g_s),
        out.view(-1, n, n).numpy(),
    )
    return out


@polar_gradient_op.register_fake
def _(a, g_r, g_s):  # type: ignore[no-untyped-def]
    return torch.empty_like(a)


polar_op.register_autograd(_polar_backward, setup_context=_polar_setup)


def _vmap_batch(in_dims: tuple[Optional[int], ...], *args: object) -> tuple[object, ...]:
    """The mapped axis of every mapped tensor first, padded so that it stays in front when the
    operator broadcasts the batch shapes (which align from the right)."""
    tails = {0: 2, 1: 2, 2: 1}  # the core axes of source, target and weights

    def rank(i: int, t: Tensor) -> int:
        return t.ndim - 1 - tails.get(i, 2)

    mapped = [(i, a) for i, (a, d) in enumerate(zip(args, in_dims)) if d is not None]
    depth = max(rank(i, torch.movedim(a, in_dims[i], 0)) for i, a in mapped)
    out = list(args)
    for i, a in mapped:
        t = torch.movedim(a, in_dims[i], 0)
        out[i] = t.reshape(t.shape[0], *[1] * (depth - rank(i, t)), *t.shape[1:])
    return tuple(out)


@torch.library.register_vmap("shapematch::align")
def _(info, in_dims, source, target, weights, scale, reflection):  # type: ignore[no-untyped-def]
    args = _vmap_batch(in_dims, source, target, weights)
    return align_op(*args, scale, reflection), (0,) * 6


@torch.library.register_vmap("shapematch::rmsd")
def _(info, in_dims, source, target, weights, scale, reflection):  # type: ignore[no-untyped-def]
    args = _vmap_batch(in_dims, source, target, weights)
    return rmsd_op(*args, scale, reflection), (0,) * 2


@torch.library.register_vmap("shapematch::polar")
def _(info, in_dims, a):  # type: ignore[no-untyped-def]
    return polar_op(torch.movedim(a, in_dims[0], 0)), (0, 0)


@torch.library.custom_op("shapematch::svd", mutates_args=())
def svd_op(a: Tensor, rotations: bool) -> tuple[Tensor, Tensor, Tensor]:
    """U, S, Vh."""
    if not uses_core(a):
        return _kernels.svd(a, rotations)
    u, s, vh = sm.svd(_array(a), rotations=rotations)
    return torch.from_numpy(u), torch.from_numpy(s), torch.from_numpy(vh)


@svd_op.register_fake
def _(a, rotations):  # type: ignore[no-untyped-def]
    return torch.empty_like(a), a.new_empty(a.shape[:-1]), torch.empty_like(a)


def _save_outputs(ctx, inputs, output):  # type: ignore[no-untyped-def]
    ctx.save_for_backward(*output)


def _core_factors_gradient(
    factors: tuple[Tensor, ...], grads: tuple[Optional[Tensor], ...]
) -> Tensor:
    """Ā from the core's ``grad::svd_gradient`` (factors ``(U, S, Vh)``) or
    ``grad::eigh_gradient`` (``(eigenvalues, eigenvectors)``), on NumPy views."""
    matrices = factors[-1]
    n = matrices.shape[-1]

    def flat(t: Tensor, values: bool) -> np.ndarray:
        return np.ascontiguousarray(_array(t)).reshape((-1, n) if values else (-1, n, n))

    kinds = [f.ndim == matrices.ndim - 1 for f in factors]  # the values' vector or a matrix
    out = np.empty((math.prod(matrices.shape[:-2]), n, n), _array(matrices).dtype)
    _core.factors_gradient(
        [flat(f, k) for f, k in zip(factors, kinds)],
        [None if g is None else flat(g, k) for g, k in zip(grads, kinds)],
        out,
    )
    return torch.from_numpy(out.reshape(matrices.shape))


def _svd_backward(ctx, g_u, g_s, g_vh):  # type: ignore[no-untyped-def]
    _no_second_derivatives()
    u, s, vh = ctx.saved_tensors
    if uses_core(u) and _eager(u, s, vh):
        return _core_factors_gradient((u, s, vh), (g_u, g_s, g_vh)), None
    return _kernels.svd_backward(u, s, vh, (g_u, g_s, g_vh), u.dtype).to(u.dtype), None


svd_op.register_autograd(_svd_backward, setup_context=_save_outputs)


@torch.library.register_vmap("shapematch::svd")
def _(info, in_dims, a, rotations):  # type: ignore[no-untyped-def]
    return svd_op(torch.movedim(a, in_dims[0], 0), rotations), (0, 0, 0)


@torch.library.custom_op("shapematch::eigh", mutates_args=())
def eigh_op(a: Tensor) -> tuple[Tensor, Tensor]:
    """eigenvalues, eigenvectors."""
    if not uses_core(a):
        return _kernels.eigh(a)
    w, v = sm.eigh(_array(a))
    return torch.from_numpy(w), torch.from_numpy(v)


@eigh_op.register_fake
def _(a):  # type: ignore[no-untyped-def]
    return a.new_empty(a.shape[:-1]), torch.empty_like(a)


def _eigh_backward(ctx, g_w, g_v):  # type: ignore[no-untyped-def]
    _no_second_derivatives()
    w, v = ctx.saved_tensors
    if uses_core(v) and _eager(w, v):
        return _core_factors_gradient((w, v), (g_w, g_v))
    return _kernels.eigh_backward(w, v, (g_w, g_v), v.dtype).to(v.dtype)


eigh_op.register_autograd(_eigh_backward, setup_context=_save_outputs)


@torch.library.register_vmap("shapematch::eigh")
def _(info, in_dims, a):  # type: ignore[no-untyped-def]
    return eigh_op(torch.movedim(a, in_dims[0], 0)), (0, 0)
