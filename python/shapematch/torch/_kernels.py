"""The forward and backward passes as batched torch operations, on any device.

The forward is the CUDA path (the CPU's runs the Rust core, ``_ops.py``) and is tested on
CPU tensors against it; the backward serves both. Everything is computed in float64 and
returned in the caller's dtype. The formulas are ``derivations/gradients.md``'s, section by
section. Shapes: point sets ``(B, n, d)`` or ``(n, d)`` (one side shared by the batch),
weights ``(B, n)``, ``(n,)`` or None.
"""

from __future__ import annotations

from typing import NamedTuple

import torch
from torch import Tensor


class ItemFit(NamedTuple):
    """One alignment's per-item quantities, in float64: its centroids and the signed SVD of
    its cross-covariance."""

    xc: Tensor  # centroids (B, d)
    yc: Tensor
    u: Tensor  # H = U diag(S) Vᵀ
    s: Tensor
    v: Tensor
    diagonal: Tensor  # D of R = V D Uᵀ: ones, the last sign det(V Uᵀ) unless reflections
    signed: Tensor  # σ̃ = D S


def item_fit(xc: Tensor, yc: Tensor, u: Tensor, s: Tensor, v: Tensor, reflection: bool) -> ItemFit:
    diagonal = torch.ones_like(s) if reflection else proper(u, v)
    return ItemFit(xc, yc, u, s, v, diagonal, diagonal * s)


class Fit(NamedTuple):
    """Everything of one alignment that its derivatives need, in float64."""

    item: ItemFit
    x: Tensor  # centred points
    y: Tensor
    w: Tensor  # weights, (B, n) or (n,) (ones without weights)
    total: Tensor  # Σw, (B,) or ()


#: The degenerate rule's cut in units of d ε σ₁: the computed singular values' own rounding
#: (a few ε σ₁ from H's sums and the SVD) stays below it, so that exactly degenerate inputs
#: are flagged whatever the rounding.
CUT = 4


def threshold(dtype: torch.dtype, d: int) -> float:
    """4 d ε of the computing dtype: the degenerate rule's relative cut, and the tolerance
    band's of the pairs' terms."""
    return CUT * d * torch.finfo(dtype).eps


def fit(source: Tensor, target: Tensor, weights: Tensor | None, reflection: bool) -> Fit:
    x, y = source.double(), target.double()
    n = x.shape[-2]
    w = torch.ones(n, dtype=torch.float64, device=x.device) if weights is None else weights
    w = w.double()
    total = w.sum(-1)
    xc, x = _centred(x, w, total)
    yc, y = _centred(y, w, total)
    h = (w[..., None] * x).mT @ y
    u, s, vh = torch.linalg.svd(h)
    return Fit(item_fit(xc, yc, u, s, vh.mT, reflection), x, y, w, total)


def _centred(p: Tensor, w: Tensor, total: Tensor) -> tuple[Tensor, Tensor]:
    """The weighted centroid and the centred points, by two passes: the second removes the
    first centroid's rounding (offset × ε, shared by every point), which section 4's
    gradients would otherwise carry, as they rely on Σ wᵢ p′ᵢ = 0."""
    first = (w[..., None] * p).sum(-2) / total[..., None]
    p = p - first[..., None, :]
    second = (w[..., None] * p).sum(-2) / total[..., None]
    return first + second, p - second[..., None, :]


def proper(u: Tensor, v: Tensor) -> Tensor:
    """D = diag(1, …, 1, sign det(U Vᵀ)), which makes U D Vᵀ (or V D Uᵀ) a rotation, also
    where the last singular value is 0."""
    d = torch.ones(u.shape[:-1], dtype=u.dtype, device=u.device)
    d[..., -1] = torch.sign(torch.linalg.det(u) * torch.linalg.det(v))
    return d


def degenerate(f: ItemFit, dtype: torch.dtype, reflection: bool) -> Tensor:
    """σ_{d−1} + σ̃_d ≤ 4 d ε σ₁ (also where σ₁ = 0), or with reflections allowed σ_d ≤ 4 d ε σ₁:
    the fit is not unique to working precision, and its derivative is lost."""
    d = f.s.shape[-1]
    gap = f.s[..., -1] if reflection else f.s[..., -2] + f.signed[..., -1]
    return gap <= threshold(dtype, d) * f.s[..., 0]


def rank(f: ItemFit, dtype: torch.dtype) -> Tensor:
    d = f.s.shape[-1]
    return (f.s > d * torch.finfo(dtype).eps * f.s[..., :1]).sum(-1)  # the core's rank


def align(
    source: Tensor, target: Tensor, weights: Tensor | None, scale: bool, reflection: bool
) -> tuple[Tensor, Tensor, Tensor, Tensor, Tensor, Tensor]:
    """Rotation, translation, scale, rmsd, rank and degenerate, as the core computes them
    (the identity and scale 1 where σ₁ = 0). Each item's point sets are first rescaled by
    powers of two (exactly) that bring their largest coordinates near 1, and its weights
    their largest: H's products then stay within float64's range at either end of the
    input's, and the residuals are formed in one unit for both sets."""
    dtype = source.dtype
    x, y = source.double(), target.double()
    sx, sy = (binade(p.abs().amax((-2, -1))) for p in (x, y))
    w = None if weights is None else weights.double()
    if w is not None:
        w = w * binade(w.amax(-1))[..., None]
    f = fit(x * sx[..., None, None], y * sy[..., None, None], w, reflection)
    m = f.item
    r = rotation(m)
    empty = m.s[..., 0] == 0
    c = torch.ones_like(m.s[..., 0])
    if scale:
        # In the rescaled units ŷ ≈ ĉ R x̂, so that c = ĉ sx / sy, and ρ sy = ŷ − ĉ R x̂.
        ss = (f.w * (f.x * f.x).sum(-1)).sum(-1)
        c = torch.where(empty | (ss == 0), c, m.signed.sum(-1) / torch.where(ss == 0, 1, ss))
        rho = f.y - c[..., None, None] * (f.x @ r.mT)
        t = (m.yc - c[..., None] * (r @ m.xc[..., None])[..., 0]) / sy[..., None]
        e = mean_square(f, rho).sqrt() / sy
        c = c * sx / sy
    else:
        unit = torch.minimum(sx, sy)  # the larger set's: the other's rounding is below it
        rho = f.y * (unit / sy)[..., None, None] - f.x @ r.mT * (unit / sx)[..., None, None]
        t = m.yc / sy[..., None] - (r @ m.xc[..., None])[..., 0] / sx[..., None]
        e = mean_square(f, rho).sqrt() / unit
    return (
        r.to(dtype),
        t.to(dtype),
        c.to(dtype),
        e.to(dtype),
        rank(m, dtype),
        degenerate(m, dtype, reflection),
    )


def mean_square(f: Fit, rho: Tensor) -> Tensor:
    """Σ wᵢ ‖ρᵢ‖² / W of residuals formed from the centred points (not from the singular
    values: no cancellation)."""
    return (f.w * (rho * rho).sum(-1)).sum(-1) / f.total


def rotation(f: ItemFit) -> Tensor:
    """R = V D Uᵀ in float64, the identity where σ₁ = 0."""
    r = (f.v * f.diagonal[..., None, :]) @ f.u.mT
    eye = torch.eye(r.shape[-1], dtype=torch.float64, device=r.device)
    return torch.where((f.s[..., 0] == 0)[..., None, None], eye, r)


def rmsd_gradient(
    source: Tensor,
    target: Tensor,
    weights: Tensor | None,
    m: Tensor,
    e: Tensor,
    ge: Tensor,
) -> tuple[Tensor, Tensor, Tensor]:
    """Section 1 from the forward's ``m`` = c R alone, no SVD: ρᵢ = y′ᵢ − c R x′ᵢ in float64 over
    the points less their two-pass centroids (formed from the forward's t, ρᵢ would carry
    the offset's rounding, |t| ε, into every point's gradient)."""
    x, y = source.double(), target.double()
    w = (
        torch.ones(x.shape[-2], dtype=torch.float64, device=x.device)
        if weights is None
        else weights.double()
    )
    total = w.sum(-1)
    x, y = _centred(x, w, total)[1], _centred(y, w, total)[1]
    m, e = m.double(), e.double()
    # ρ and e in units of a power of two near e (an exact rescaling): 1/e, ‖ρ‖² and e² leave
    # float64's range at the ends of the input's otherwise.
    unit = binade(e)
    rho = (y - x @ m.mT) * unit[..., None, None]
    e = e * unit
    k = torch.where(e > 0, ge.double() / torch.where(e > 0, e, 1), 0) / total
    gy = (k[..., None] * w)[..., None] * rho
    gx = -(gy @ m)
    gw = 0.5 * k[..., None] * ((rho * rho).sum(-1) - (e * e)[..., None]) / unit[..., None]
    return gx, gy, gw


#: Where products of two coordinates and a weight stay within float64's range (H's sums, Sₓ,
#: the squared residuals), for coordinates and weights of at most this size and at least its
#: inverse.
SAFE = 2.0**250


def rescaling(
    source: Tensor, target: Tensor, weights: Tensor | None, check: bool
) -> tuple[Tensor, Tensor | None, tuple[Tensor, Tensor, Tensor | None]] | None:
    """For float64 inputs: per item a power of two s near 1/max |coordinate| (one for both
    sets) and sw near 1/max w, and the inputs times them (broadcast to the batch); with
    ``check``, None where every coordinate and weight is within [1/SAFE, SAFE] (the check
    reads the values, which a traced backward cannot branch on). None for float32 inputs,
    whose values cannot get there."""
    if source.dtype != torch.float64:
        return None
    m = torch.maximum(source.abs().amax((-2, -1)), target.abs().amax((-2, -1)))
    wm = None if weights is None else weights.amax(-1)

    def outside(v: Tensor) -> bool:
        return bool((((v > SAFE) | ((v < 1 / SAFE) & (v > 0))) & torch.isfinite(v)).any())

    if check and not outside(m) and (wm is None or not outside(wm)):
        return None
    s = binade(m)
    x, y = source * s[..., None, None], target * s[..., None, None]
    if weights is None or wm is None:
        return s, None, (x, y, None)
    sw = binade(wm)
    return s, sw, (x, y, weights * sw[..., None])


def binade(m: Tensor) -> Tensor:
    """A power of two near 1/m, within 2^±1000 (1 where m is 0 or not finite): an exact
    rescaling that brings m near 1."""
    live = torch.isfinite(m) & (m > 0)
    exponent = torch.frexp(torch.where(live, m, 1)).exponent.clamp(-1000, 1000)
    return torch.where(live, torch.ldexp(torch.ones_like(m), -exponent), 1)


def rotation_vjp(
    u: Tensor, signed: Tensor, s1: Tensor, r: Tensor, g: Tensor, dtype: torch.dtype
) -> Tensor:
    """Section 2: Ā = 2 R U (F ∘ skew(Uᵀ Rᵀ Ḡ U)) Uᵀ for the polar factor R of A = R S,
    S = U diag(σ̃) Uᵀ; pairs with σ̃ᵢ + σ̃ⱼ ≤ 4 d ε σ₁ (ε of the caller's ``dtype``, the
    degenerate rule's) get F = 0."""
    d = signed.shape[-1]
    pair = signed[..., :, None] + signed[..., None, :]
    cut = threshold(dtype, d) * s1[..., None, None]
    keep = pair > cut
    gh = u.mT @ r.mT @ g @ u
    # Divided, not multiplied by 1/pair: that overflows for subnormal matrices and meets 0.
    y = torch.where(keep, (gh - gh.mT) / (2 * torch.where(keep, pair, 1)), 0)
    return 2 * r @ u @ y @ u.mT


class ItemTerms(NamedTuple):
    """The alignment's derivative reduced to each item (float64): what every point then gets
    from sections 3 and 4 (``H̄``, the centroids' x̄̄ and ȳ̄, and ``k c`` of the scale)."""

    h: Tensor  # (B, d, d)
    gxc: Tensor  # (B, d)
    gyc: Tensor
    kc: Tensor  # (B,)


def item_terms(
    f: ItemFit,
    sx: Tensor,
    c: Tensor,
    grads: tuple[Tensor | None, Tensor | None, Tensor | None],
    scale: bool,
    dtype: torch.dtype,
) -> ItemTerms:
    """Sections 2 and 3 per item from the rotation's, translation's and scale's gradients
    (None where the loss does not use them): R from ``f``'s float64 SVD of the two-pass H,
    whose error does not grow with the points' offset (a far offset costs the core's R
    digits). ``sx`` is Σ wᵢ ‖x′ᵢ‖²."""
    g_r, g_t, g_c = (None if g is None else g.double() for g in grads)
    r = rotation(f)
    b, d = f.s.shape[:-1], f.s.shape[-1]
    dev = r.device
    zeros = torch.zeros
    gr = zeros((*b, d, d), dtype=torch.float64, device=dev) if g_r is None else g_r
    gc = zeros(b, dtype=torch.float64, device=dev) if g_c is None else g_c.clone()
    gxc = zeros((*b, d), dtype=torch.float64, device=dev)
    gyc = zeros((*b, d), dtype=torch.float64, device=dev)
    if g_t is not None:  # section 3: t = ȳ − c R x̄
        gyc = gyc + g_t
        gxc = gxc - c[..., None] * (r.mT @ g_t[..., None])[..., 0]
        gr = gr - c[..., None, None] * (g_t[..., :, None] * f.xc[..., None, :])
        gc = gc - (g_t * (r @ f.xc[..., None])[..., 0]).sum(-1)
    gh = zeros((*b, d, d), dtype=torch.float64, device=dev)
    kc = zeros(b, dtype=torch.float64, device=dev)
    empty = f.s[..., 0] == 0
    if scale:  # section 3: c = Σσ̃ / Sₓ
        live = ~empty & (sx > 0)
        k = torch.where(live, gc / torch.where(live, sx, 1), 0)
        gh = gh + k[..., None, None] * r.mT
        kc = k * c
    # Section 2 on A = Hᵀ (whose polar factor is R, with S's eigenvectors U).
    ga = rotation_vjp(f.u, f.signed, f.s[..., 0], r, gr, dtype)
    gh = gh + torch.where(empty[..., None, None], 0, ga.mT)
    return ItemTerms(gh, gxc, gyc, kc)


def align_backward(
    f: Fit,
    inputs: tuple[Tensor, Tensor, Tensor | None],
    r: Tensor,
    c: Tensor,
    e: Tensor,
    grads: tuple[Tensor | None, Tensor | None, Tensor | None, Tensor | None],
    scale: bool,
    dtype: torch.dtype,
) -> tuple[Tensor, Tensor, Tensor]:
    """∂L/∂x, ∂L/∂y, ∂L/∂w (float64, per item of the batch ``B``) from the outputs'
    gradients (rotation, translation, scale, rmsd; None for those the loss does not use).

    Section 1 takes the forward's ``r`` and ``c`` (the residuals are formed from them and
    the centred points); the others :func:`item_terms`, then section 4 point by point."""
    sx = (f.w * (f.x * f.x).sum(-1)).sum(-1)
    m = item_terms(f.item, sx, c.double(), grads[:3], scale, dtype)
    if grads[3] is not None:  # section 1
        gx, gy, gw = rmsd_gradient(*inputs, c[..., None, None] * r, e, grads[3])
    else:
        gx, gy = torch.zeros_like(f.x), torch.zeros_like(f.y)
        gw = torch.zeros(f.x.shape[:-1], dtype=torch.float64, device=f.x.device)
    kc = m.kc[..., None]
    gx = gx - (2 * kc * f.w)[..., None] * f.x
    gw = gw - kc * (f.x * f.x).sum(-1)
    # Section 4: H = Σ wᵢ x′ᵢ y′ᵢᵀ, then the centroids.
    gx = gx + f.w[..., None] * (f.y @ m.h.mT)
    gy = gy + f.w[..., None] * (f.x @ m.h)
    gw = gw + ((f.x @ m.h) * f.y).sum(-1)
    wn = f.w / f.total[..., None]
    gx = gx + wn[..., None] * m.gxc[..., None, :]
    gy = gy + wn[..., None] * m.gyc[..., None, :]
    gw = (
        gw
        + ((f.x @ m.gxc[..., None])[..., 0] + (f.y @ m.gyc[..., None])[..., 0]) / f.total[..., None]
    )
    return gx, gy, gw


def polar(a: Tensor) -> tuple[Tensor, Tensor]:
    """Section 5's forward: R = U_A D V_Aᵀ (proper), S = sym(Rᵀ A)."""
    r, s, _ = polar_fit(a)
    return r.to(a.dtype), s.to(a.dtype)


def polar_fit(a: Tensor) -> tuple[Tensor, Tensor, tuple[Tensor, Tensor, Tensor]]:
    """R, S and (S's eigenvectors, σ̃, σ₁); NaN for the matrices with a NaN or Inf, as the
    core's (the SVD itself gets zeros there)."""
    bad = ~torch.isfinite(a).all(-1).all(-1)[..., None, None]
    a64 = torch.where(bad, 0, a.double())
    u, s, vh = torch.linalg.svd(a64)
    v = vh.mT
    diagonal = proper(u, v)
    r = (u * diagonal[..., None, :]) @ vh
    st = r.mT @ a64
    signed = s * diagonal
    nan = torch.tensor(torch.nan, dtype=torch.float64, device=a.device)
    r = torch.where(bad, nan, r)
    return r, torch.where(bad, nan, (st + st.mT) / 2), (v, signed, s[..., 0])


def polar_backward(a: Tensor, g_r: Tensor | None, g_s: Tensor | None) -> Tensor:
    """Section 5: Ā from R̄ and S̄ (float64; the degenerate rule in ``a``'s dtype)."""
    r, _, (v, signed, s1) = polar_fit(a)
    a64 = a.double()  # NaN in, NaN gradient out: r is NaN there
    gr = torch.zeros_like(r) if g_r is None else g_r.double()
    ga = torch.zeros_like(r)
    if g_s is not None:
        gs = g_s.double()
        gs = (gs + gs.mT) / 2
        gr = gr + a64 @ gs
        ga = ga + r @ gs
    return ga + rotation_vjp(v, signed, s1, r, gr, a.dtype)


def _finite_or_zero(a: Tensor, lower: bool = False) -> tuple[Tensor, Tensor]:
    """``a`` in float64 with the non-finite matrices zeroed (LAPACK is not asked about them),
    and the mask of those matrices, shaped to broadcast over a matrix."""
    read = a.tril() if lower else a
    bad = ~torch.isfinite(read).all(-1).all(-1)[..., None, None]
    return torch.where(bad, 0, a.double()), bad


def svd(a: Tensor, rotations: bool) -> tuple[Tensor, Tensor, Tensor]:
    """U, S, Vh as the core returns them: S descending; with ``rotations``, det U = det Vh = 1
    and the sign on the last singular value. NaN for the matrices with a NaN or Inf."""
    a64, bad = _finite_or_zero(a)
    u, s, vh = torch.linalg.svd(a64)
    if rotations:
        du, dv = torch.sign(torch.linalg.det(u)), torch.sign(torch.linalg.det(vh))
        last = torch.ones_like(s)
        u = u * torch.cat([last[..., :-1], du[..., None]], -1)[..., None, :]
        vh = vh * torch.cat([last[..., :-1], dv[..., None]], -1)[..., :, None]
        s = torch.cat([s[..., :-1], (s[..., -1] * du * dv)[..., None]], -1)
    nan = torch.tensor(torch.nan, dtype=torch.float64, device=a.device)
    u, vh = torch.where(bad, nan, u), torch.where(bad, nan, vh)
    s = torch.where(bad[..., 0], nan, s)
    # LAPACK's factors come column-major; the core's (and the fake tensors') are row-major.
    return (
        u.to(a.dtype).contiguous(),
        s.to(a.dtype),
        vh.to(a.dtype).contiguous(),
    )


def _over_gaps(values: Tensor, sign: int, dtype: torch.dtype, numerator: Tensor) -> Tensor:
    """``numerator/(λⱼ + sign·λᵢ)`` at ``[..., i, j]``, 0 where ``|λⱼ + sign·λᵢ| ≤ 4 n ε
    max|λ|`` (the diagonal of the differences included): section 6's tolerance band. Divided,
    not multiplied by the inverse, which overflows for subnormal matrices and meets 0."""
    n = values.shape[-1]
    gap = values[..., None, :] + sign * values[..., :, None]
    cut = threshold(dtype, n) * values.abs().amax(-1)[..., None, None]
    keep = gap.abs() > cut
    return torch.where(keep, numerator / torch.where(keep, gap, 1), 0)


def svd_backward(
    u: Tensor,
    s: Tensor,
    vh: Tensor,
    grads: tuple[Tensor | None, Tensor | None, Tensor | None],
    dtype: torch.dtype,
) -> Tensor:
    """Section 6: Ā = U (diag S̄ + ½ E ∘ (X − Xᵀ) + ½ G ∘ (Y − Yᵀ)) Vᵀ with X = UᵀŪ + VᵀV̄,
    Y = UᵀŪ − VᵀV̄, Eᵢⱼ = 1/(σⱼ − σᵢ), Gᵢⱼ = 1/(σⱼ + σᵢ) over the (signed) singular values,
    both 0 inside the band (float64; the band in ``dtype``'s ε)."""
    u, s, vh = u.double(), s.double(), vh.double()
    g_u, g_s, g_vh = (None if g is None else g.double() for g in grads)
    p = torch.zeros_like(u) if g_s is None else torch.diag_embed(g_s)
    if g_u is not None or g_vh is not None:
        j = torch.zeros_like(u) if g_u is None else u.mT @ g_u
        k = torch.zeros_like(u) if g_vh is None else vh @ g_vh.mT
        x, y = j + k, j - k
        p = p + 0.5 * (_over_gaps(s, -1, dtype, x - x.mT) + _over_gaps(s, 1, dtype, y - y.mT))
    return u @ p @ vh


def eigh(a: Tensor) -> tuple[Tensor, Tensor]:
    """Eigenvalues ascending and eigenvectors from the lower triangle; NaN for the matrices
    with a NaN or Inf there."""
    a64, bad = _finite_or_zero(a, lower=True)
    w, v = torch.linalg.eigh(a64, UPLO="L")
    nan = torch.tensor(torch.nan, dtype=torch.float64, device=a.device)
    v = torch.where(bad, nan, v).to(a.dtype).contiguous()
    return torch.where(bad[..., 0], nan, w).to(a.dtype), v


def eigh_backward(
    w: Tensor, v: Tensor, grads: tuple[Tensor | None, Tensor | None], dtype: torch.dtype
) -> Tensor:
    """Section 7: the symmetric Ā = V (diag Λ̄ + F ∘ skew(VᵀV̄)) Vᵀ, Fᵢⱼ = 1/(λⱼ − λᵢ) (0 inside
    the band), returned on the lower triangle that the forward reads (the entries below the
    diagonal stand for both of their places)."""
    w, v = w.double(), v.double()
    g_w, g_v = (None if g is None else g.double() for g in grads)
    m = torch.zeros_like(v) if g_w is None else torch.diag_embed(g_w)
    if g_v is not None:
        x = v.mT @ g_v
        m = m + _over_gaps(w, -1, dtype, x - x.mT) / 2
    sym = v @ m @ v.mT
    return sym.tril() + sym.tril(-1)
