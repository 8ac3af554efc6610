"""shapematch.torch's svd and eigh: values against the NumPy API, gradients against 60-digit
mpmath central differences of the exact decompositions (gauge-invariant losses, repeated
values included), the stated rule at repeated values, no NaN or Inf over the adversarial
classes, and the torch integrations. Every test runs through both paths (the Rust core, and
the batched torch operations CUDA tensors take, here on CPU tensors)."""

from __future__ import annotations

import mpmath
import numpy as np
import pytest
import test_torch
import torch

import shapematch as sm
import shapematch.torch as smt
from reference import adversarial, rotation, with_singular_values
from shapematch.torch import _ops

mp = mpmath.mp
path = test_torch.path  # the two paths' fixture, shared
EPS = test_torch.EPS


# ---------------------------------------------------------------------------------------
# The exact reference: mpmath's decompositions in 60 digits, and directional derivatives of
# gauge-invariant losses by central differences with a step of 1e-20.


def _mp(a) -> mpmath.matrix:
    return mp.matrix([[mp.mpf(float(v)) for v in row] for row in a])


def exact_svd(a: mpmath.matrix, rotations: bool):
    u, s, vh = mp.svd_r(a)
    n = a.rows
    if rotations:
        du, dv = mp.sign(mp.det(u)), mp.sign(mp.det(vh))
        for i in range(n):
            u[i, n - 1] *= du
            vh[n - 1, i] *= dv
        s[n - 1] *= du * dv
    return u, s, vh


def exact_eigh(a: mpmath.matrix):
    n = a.rows
    sym = mp.matrix(n, n)
    for i in range(n):
        for j in range(n):
            sym[i, j] = a[max(i, j), min(i, j)]  # the lower triangle, as eigh reads it
    w, q = mp.eigsy(sym)
    order = sorted(range(n), key=lambda k: w[k])
    return [w[k] for k in order], q, order


def _inner(g, m) -> mpmath.mpf:
    return sum(mp.mpf(float(g[i, j])) * m[i, j] for i in range(m.rows) for j in range(m.cols))


def svd_loss(kind: str, coefs, rotations: bool):
    """A loss of (U, S, Vh) in mpmath and in torch. ``kind``: "cubes" Σσ³, "polar" ⟨G, U Vh⟩,
    "top" ⟨G, u₁u₁ᵀ⟩ + ⟨G′, v₁v₁ᵀ⟩ (gauge-invariant where σ₁ is separated), "all" a linear
    function of every factor (gauge-dependent: only where the singular values are distinct)."""
    g1, g2, c = coefs

    def exact(a):
        u, s, vh = exact_svd(a, rotations)
        n = a.rows
        if kind == "cubes":
            return sum(s[k] ** 3 for k in range(n))
        if kind == "polar":
            return _inner(g1, u * vh)
        if kind == "top":
            u1, v1 = u[:, 0], vh[0, :].T
            return _inner(g1, u1 * u1.T) + _inner(g2, v1 * v1.T)
        # Signs fixed as the forward's would be continuous: U's first row non-negative.
        for k in range(n):
            if u[0, k] < 0:
                for i in range(n):
                    u[i, k], vh[k, i] = -u[i, k], -vh[k, i]
        return _inner(g1, u) + _inner(g2, vh) + sum(mp.mpf(c[k]) * s[k] for k in range(n))

    def ours(f):
        u, s, vh = f
        g1t, g2t = torch.tensor(g1), torch.tensor(g2)
        if kind == "cubes":
            return (s**3).sum()
        if kind == "polar":
            return (g1t * (u @ vh)).sum()
        if kind == "top":
            u1, v1 = u[:, :1], vh[:1].T
            return (g1t * (u1 @ u1.T)).sum() + (g2t * (v1 @ v1.T)).sum()
        sign = torch.where(u[0] < 0, -1.0, 1.0).to(u.dtype)
        u, vh = u * sign, vh * sign[:, None]
        return (g1t * u).sum() + (g2t * vh).sum() + (torch.tensor(c) * s).sum()

    return exact, ours


def eigh_loss(kind: str, coefs):
    """As :func:`svd_loss` for (eigenvalues, eigenvectors): "cubes" Σλ³, "top" ⟨G, v v ᵀ⟩ of
    the largest eigenvalue's vector, "all" linear in both (distinct eigenvalues only)."""
    g1, _, c = coefs

    def exact(a):
        w, q, order = exact_eigh(a)
        n = a.rows
        if kind == "cubes":
            return sum(x**3 for x in w)
        if kind == "top":
            v = q[:, order[-1]]
            return _inner(g1, v * v.T)
        v = mp.matrix(n, n)
        for k, o in enumerate(order):
            flip = -1 if q[0, o] < 0 else 1
            for i in range(n):
                v[i, k] = flip * q[i, o]
        return _inner(g1, v) + sum(mp.mpf(c[k]) * w[k] for k in range(n))

    def ours(f):
        w, v = f
        g1t = torch.tensor(g1)
        if kind == "cubes":
            return (w**3).sum()
        if kind == "top":
            top = v[:, -1:]
            return (g1t * (top @ top.T)).sum()
        sign = torch.where(v[0] < 0, -1.0, 1.0).to(v.dtype)
        return (g1t * (v * sign)).sum() + (torch.tensor(c) * w).sum()

    return exact, ours


def exact_directional(exact, a: np.ndarray, da: np.ndarray) -> float:
    with mp.workdps(60):
        h = mp.mpf("1e-20")
        am, dm = _mp(a), _mp(da)
        return float((exact(am + h * dm) - exact(am - h * dm)) / (2 * h))


def our_directional(ours, call, a: np.ndarray, da: np.ndarray) -> float:
    at = torch.tensor(a, requires_grad=True)
    ours(call(at)).backward()
    return float((at.grad * torch.tensor(da)).sum())


SPECTRA = {
    "distinct3": [3.0, 2.0, 1.0],
    "repeated_bottom": [3.0, 1.0, 1.0],
    "repeated_top": [2.0, 2.0, 1.0],
    "all_equal": [1.5, 1.5, 1.5],
    "rank2": [2.0, 1.0, 0.0],
    "negative_det": [3.0, 2.0, -1.0],
    "distinct2": [2.0, 0.5],
    "repeated2": [1.0, 1.0],
}


def _applies(kind: str, s, signed: bool) -> bool:
    """Whether the loss is differentiable at singular values (or eigenvalues) ``s``."""
    s = sorted(s, reverse=True) if signed else sorted(np.abs(s), reverse=True)
    if kind == "all":  # distinct; and unsigned values through 0 flip a singular vector
        return all(a - b > 0.1 for a, b in zip(s, s[1:])) and (signed or s[-1] > 0.1)
    if kind == "top":
        return s[0] - s[1] > 0.1
    if kind == "polar":
        return s[-2] + s[-1] > 0.1
    return True


def _svd_case(spectrum: str, kind: str, rotations: bool):
    """The matrix, and whether the loss is differentiable there: rotations=True moves det A's
    sign onto σ_d (so "polar" needs σ_{d−1} + σ̃_d > 0)."""
    sv = SPECTRA[spectrum]
    rng = np.random.default_rng(len(spectrum) + 7 * len(kind))
    a = with_singular_values(sv, rng)
    signed = list(np.abs(sv))
    if rotations and np.linalg.det(a) < 0:
        signed[-1] = -signed[-1]
    return a, rng, _applies(kind, signed, signed=rotations)


SVD_CASES = [
    (spectrum, kind, rotations)
    for spectrum in sorted(SPECTRA)
    for kind in ("cubes", "polar", "top", "all")
    for rotations in (False, True)
    if _svd_case(spectrum, kind, rotations)[2]
]


@pytest.mark.parametrize(("spectrum", "kind", "rotations"), SVD_CASES)
def test_svd_gradients_are_the_exact_derivatives(path, spectrum, kind, rotations):
    a, rng, _ = _svd_case(spectrum, kind, rotations)
    n = a.shape[0]
    coefs = (rng.standard_normal((n, n)), rng.standard_normal((n, n)), rng.standard_normal(n))
    exact_fn, ours_fn = svd_loss(kind, coefs, rotations)
    for trial in range(2):
        da = rng.standard_normal((n, n))
        exact = exact_directional(exact_fn, a, da)
        ours = our_directional(ours_fn, lambda t: smt.svd(t, rotations=rotations), a, da)
        assert abs(ours - exact) <= 1e-9 * (1 + abs(exact)), (trial, ours, exact)


EIGEN_SPECTRA = {
    "distinct3": [-1.0, 0.5, 2.0],
    "repeated_bottom": [1.0, 1.0, 3.0],
    "repeated_top": [-2.0, 1.5, 1.5],
    "all_equal": [0.7, 0.7, 0.7],
    "with_zero": [-1.0, 0.0, 2.0],
    "distinct2": [-0.5, 2.0],
    "repeated2": [1.0, 1.0],
}


EIGH_CASES = [
    (spectrum, kind)
    for spectrum in sorted(EIGEN_SPECTRA)
    for kind in ("cubes", "top", "all")
    if _applies(kind, EIGEN_SPECTRA[spectrum], signed=True)
]


@pytest.mark.parametrize(("spectrum", "kind"), EIGH_CASES)
def test_eigh_gradients_are_the_exact_derivatives(path, spectrum, kind):
    lam = EIGEN_SPECTRA[spectrum]
    rng = np.random.default_rng(len(spectrum) + 5 * len(kind))
    n = len(lam)
    q = rotation(n, rng)
    a = q @ np.diag(lam) @ q.T
    a = np.tril(a) + np.triu(rng.standard_normal((n, n)), 1)  # above the diagonal: unread
    coefs = (rng.standard_normal((n, n)), None, rng.standard_normal(n))
    exact_fn, ours_fn = eigh_loss(kind, coefs)
    for trial in range(2):
        da = rng.standard_normal((n, n))
        exact = exact_directional(exact_fn, a, da)
        ours = our_directional(ours_fn, smt.eigh, a, da)
        assert abs(ours - exact) <= 1e-9 * (1 + abs(exact)), (trial, ours, exact)


def test_gradcheck(path):
    g = torch.Generator().manual_seed(2)
    for n in (2, 3):
        a = torch.randn(4, n, n, generator=g, dtype=torch.float64, requires_grad=True)
        for rotations in (False, True):

            def factors(a, rotations=rotations):
                return tuple(smt.svd(a, rotations=rotations))

            assert torch.autograd.gradcheck(factors, (a,))
        assert torch.autograd.gradcheck(lambda a: tuple(smt.eigh(a)), (a,))


def test_the_rule_at_repeated_singular_values():
    """At Σ = σI every gauge-invariant loss's E terms are 0/0. The polar factor U Vh, whose
    turns inside the block change nothing near the input, has its exact gradient (checked
    by gradcheck against central differences); U diag(S) Vh = A, whose true gradient is the
    identity map, loses exactly the symmetric part of Uᵀ Ḡ V (derivations/gradients.md,
    section 6: no rule on the factors' gradients can recover it), and stays finite."""
    rng = np.random.default_rng(9)
    q1, q2 = rotation(3, rng), rotation(3, rng)
    a = torch.tensor(2.0 * q1 @ q2.T, requires_grad=True)
    assert torch.autograd.gradcheck(lambda a: (lambda f: f.U @ f.Vh)(smt.svd(a)), (a,))
    g = torch.tensor(rng.standard_normal((3, 3)))
    u, s, vh = smt.svd(a)
    ((u * s[None, :]) @ vh * g).sum().backward()
    gh = u.detach().T @ g @ vh.detach().T
    kept = torch.diag_embed(torch.diagonal(gh)) + (gh - gh.T) / 2
    torch.testing.assert_close(a.grad, u.detach() @ kept @ vh.detach(), rtol=0, atol=1e-12)


# ---------------------------------------------------------------------------------------
# Values, NaN, adversarial classes


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_values_are_the_numpy_apis(path, dtype):
    rng = np.random.default_rng(3)
    for n in (2, 3):
        mats = np.stack([m for _, m in adversarial(n, EPS[dtype], rng)]).astype(dtype_np(dtype))
        t = torch.tensor(mats)
        tol = 100 * EPS[dtype] * np.linalg.norm(mats, axis=(-2, -1)).max()
        for rotations in (False, True):
            want = sm.svd(mats, rotations=rotations)
            got = smt.svd(t, rotations=rotations)
            assert all(x.dtype == dtype for x in got)
            np.testing.assert_allclose(got.S.numpy(), want.S, atol=tol)
            back = (got.U * got.S[..., None, :]) @ got.Vh
            np.testing.assert_allclose(back.numpy(), mats, atol=2 * tol)
            for m in (got.U, got.Vh):
                eye = m @ m.mT
                np.testing.assert_allclose(
                    eye.numpy(), np.broadcast_to(np.eye(n), eye.shape), atol=tol
                )
            if rotations:
                np.testing.assert_allclose(torch.linalg.det(got.U.double()).numpy(), 1, atol=tol)
                np.testing.assert_allclose(torch.linalg.det(got.Vh.double()).numpy(), 1, atol=tol)
        sym = np.tril(mats) + np.tril(mats, -1).transpose(0, 2, 1)
        want = sm.eigh(mats)
        got = smt.eigh(t)
        np.testing.assert_allclose(got.eigenvalues.numpy(), want.eigenvalues, atol=tol)
        v = got.eigenvectors.double()
        resid = torch.tensor(sym).double() @ v - v * got.eigenvalues.double()[..., None, :]
        assert float(resid.abs().max()) <= 2 * tol


def dtype_np(dtype: torch.dtype):
    return np.float32 if dtype == torch.float32 else np.float64


def test_the_core_path_returns_the_numpy_apis_bits():
    rng = np.random.default_rng(4)
    mats = rng.standard_normal((5, 3, 3))
    for rotations in (False, True):
        for got, want in zip(
            smt.svd(torch.tensor(mats), rotations=rotations), sm.svd(mats, rotations=rotations)
        ):
            np.testing.assert_array_equal(got.numpy(), want)
    for got, want in zip(smt.eigh(torch.tensor(mats)), sm.eigh(mats)):
        np.testing.assert_array_equal(got.numpy(), want)


def test_non_finite_matrices_give_nan_for_those_only(path):
    a = torch.tensor(
        [[[1.0, 2.0], [3.0, 4.0]], [[np.nan, 0.0], [0.0, 1.0]], [[1.0, 0.0], [np.inf, 1.0]]],
        requires_grad=True,
    )
    u, s, vh = smt.svd(a)
    assert torch.isnan(s[1:]).all() and torch.isnan(u[1:]).all() and torch.isnan(vh[1:]).all()
    assert torch.isfinite(s[0]).all() and torch.isfinite(u[0]).all()
    (u.sum() + s.sum()).backward()
    assert torch.isfinite(a.grad[0]).all() and torch.isnan(a.grad[1:]).all()
    # eigh reads the lower triangle only: NaN above the diagonal changes nothing.
    b = torch.tensor([[[2.0, np.nan], [1.0, 2.0]], [[np.nan, 0.0], [0.0, 1.0]]])
    w, v = smt.eigh(b)
    torch.testing.assert_close(w[0], torch.tensor([1.0, 3.0]))
    assert torch.isnan(w[1]).all() and torch.isnan(v[1]).all()


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_no_nan_or_inf_over_the_adversarial_classes(path, dtype):
    g = torch.Generator().manual_seed(1)
    for n in (2, 3):
        mats = np.stack([m for _, m in adversarial(n, EPS[dtype], np.random.default_rng(n))])
        big = (1e30 if dtype == torch.float32 else 1e300) ** 0.5
        for scale in (1.0, 1e-30, big):
            a = torch.tensor(scale * mats, dtype=dtype, requires_grad=True)
            outs = (*smt.svd(a), *smt.svd(a, rotations=True), *smt.eigh(a))
            loss = sum((o * torch.randn(o.shape, generator=g, dtype=dtype)).sum() for o in outs)
            loss.backward()
            for label, t in [*enumerate(outs), ("grad", a.grad)]:
                assert torch.isfinite(t).all(), (n, scale, label)


# ---------------------------------------------------------------------------------------
# dtypes, errors, torch.library


SCALE_EXPONENTS = {torch.float32: (-120, -60, 60, 120), torch.float64: (-1000, -500, 500, 1000)}


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_gradients_scale_with_the_matrix_over_the_range(path, dtype):
    """Over the dtype's normal range: the factors of 2ᵏ A are A's (U, V, R) or 2ᵏ times them
    (S, the stretch, the eigenvalues), so a loss ⟨G, ·⟩ of each has gradient 2⁻ᵏ or 1 times
    its gradient at A: computed at 2ᵏ A within 1e3 ε of that (the homogeneity is exact), and
    finite."""
    g = torch.Generator().manual_seed(4)
    a = torch.randn(20, 3, 3, generator=g, dtype=torch.float64)
    a = (a + a.mT) / 2  # symmetric, so that eigh's vectors are its own
    weights = [torch.randn(20, 3, 3, generator=g, dtype=torch.float64) for _ in range(4)]

    def losses(m: torch.Tensor, k: int) -> dict[str, torch.Tensor]:
        # The scale-invariant factors' terms times 2ᵏ: every gradient is then A's.
        u, sv, vh = smt.svd(m)
        r, st = smt.polar(m)
        lam, vec = smt.eigh(m)
        unit = 2.0**k
        return {
            "svd U Vh": (weights[0] * (u @ vh)).sum() * unit,
            "svd S": (weights[1][..., 0] * sv).sum(),
            "polar": (weights[2] * r).sum() * unit + (weights[3] * st).sum(),
            "eigh": (weights[1][..., 1] * lam).sum() + (weights[0] * vec * vec).sum() * unit,
        }

    base = a.to(dtype).double()  # the values the scaled matrices hold exactly
    for name in losses(base, 0):
        m = base.clone().requires_grad_()
        want = torch.autograd.grad(losses(m.to(dtype), 0)[name], m)[0]
        for k in SCALE_EXPONENTS[dtype]:
            scaled = (base * 2.0**k).to(dtype).requires_grad_()
            got = torch.autograd.grad(losses(scaled, k)[name], scaled)[0].double()
            assert torch.isfinite(got).all(), f"{name} at 2^{k}"
            err = float((got - want).abs().max() / want.abs().max())
            assert err <= 1e3 * EPS[dtype], f"{name} at 2^{k}: off by {err / EPS[dtype]:.3g} ε"


def test_bounded_gradients_of_subnormal_matrices(path):
    """float64 matrices of subnormal entries (2⁻¹⁰⁶⁰): the gradients that do not grow like 1/σ
    (∂ΣS/∂A = U Vh, ∂Σλ/∂A, ∂ tr S/∂A) are finite and those at A (to the subnormals' own
    few digits), though the inverse gaps 1/(σⱼ ∓ σᵢ) overflow there."""
    g = torch.Generator().manual_seed(6)
    a = torch.randn(20, 3, 3, generator=g, dtype=torch.float64)
    tiny = 2.0**-1060
    calls = {
        "svd S": lambda m: smt.svd(m).S.sum(),
        "eigh values": lambda m: smt.eigh(m).eigenvalues.sum(),
        "polar stretch": lambda m: smt.polar(m).stretch.diagonal(dim1=-2, dim2=-1).sum(),
    }
    for name, call in calls.items():
        m = a.clone().requires_grad_()
        want = torch.autograd.grad(call(m), m)[0]
        m = (a * tiny).requires_grad_()
        got = torch.autograd.grad(call(m), m)[0]
        assert torch.isfinite(got).all(), name
        assert float((got - want).abs().max()) < 1e-2, name


def test_low_precision_computes_in_float32_and_mixed_layouts(path):
    a = torch.tensor([[3.0, 1.0], [0.5, 2.0]])
    for low in (torch.float16, torch.bfloat16):
        got = smt.svd(a.to(low))
        assert all(x.dtype == low for x in got)
        torch.testing.assert_close(got.S, smt.svd(a.to(low).float()).S.to(low), rtol=0, atol=0)
        assert all(x.dtype == low for x in smt.eigh(a.to(low)))
    assert smt.eigh(torch.tensor([[2, 0], [1, 2]])).eigenvalues.dtype == torch.float64


def test_bad_inputs_are_refused():
    for call in (
        lambda: smt.svd(torch.randn(4, 4)),
        lambda: smt.eigh(torch.randn(3, 2)),
        lambda: smt.svd(torch.randn(3)),
    ):
        with pytest.raises(ValueError, match=r"\(\.\.\., 2, 2\) or \(\.\.\., 3, 3\)"):
            call()
    with pytest.raises(ValueError, match="must be real"):
        smt.eigh(torch.eye(2, dtype=torch.complex64))
    a = torch.randn(3, 3, dtype=torch.float64, requires_grad=True)
    for loss in (smt.svd(a).U.sum(), smt.eigh(a).eigenvalues.sum()):
        with pytest.raises(RuntimeError, match="first derivatives only"):
            torch.autograd.grad(loss, a, create_graph=True)


def test_the_operators_pass_opcheck(path):
    g = torch.Generator().manual_seed(3)
    for args in [
        (_ops.svd_op, (torch.randn(5, 3, 3, generator=g, requires_grad=True), False)),
        (
            _ops.svd_op,
            (torch.randn(2, 2, generator=g, dtype=torch.float64, requires_grad=True), True),
        ),
        (
            _ops.eigh_op,
            (torch.randn(4, 3, 3, generator=g, dtype=torch.float64, requires_grad=True),),
        ),
    ]:
        result = torch.library.opcheck(*args)
        assert set(result.values()) == {"SUCCESS"}, result


def test_compile_and_vmap(path):
    g = torch.Generator().manual_seed(4)
    a = torch.randn(3, 4, 3, 3, generator=g, dtype=torch.float64, requires_grad=True)

    def step(a):
        u, s, vh = smt.svd(a)
        w, _ = smt.eigh(a.mT @ a)
        return (u @ vh).sum() + s.square().sum() + w.sum()

    compiled = torch.compile(step, fullgraph=True, backend="aot_eager")
    compiled(a).backward()
    g_compiled = a.grad.clone()
    a.grad = None
    step(a).backward()
    torch.testing.assert_close(g_compiled, a.grad)
    mapped = torch.func.vmap(lambda a: smt.svd(a).S, in_dims=1)(a.detach())
    torch.testing.assert_close(mapped, smt.svd(a.detach()).S.movedim(1, 0))
    mapped = torch.func.vmap(lambda a: smt.eigh(a).eigenvalues, in_dims=1)(a.detach())
    torch.testing.assert_close(mapped, smt.eigh(a.detach()).eigenvalues.movedim(1, 0))
