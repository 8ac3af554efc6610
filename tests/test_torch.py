"""shapematch.torch: values against the NumPy API, gradients against 60-digit mpmath finite
differences of the exact optimum (not our own backward), the degenerate rule, no NaN or Inf
over the adversarial classes, and the torch integrations (opcheck, compile, vmap, dtypes).

Every test runs through both paths: the Rust core (CPU tensors) and the batched torch
operations that CUDA tensors take, here on CPU tensors.
"""

from __future__ import annotations

from fractions import Fraction

import mpmath
import numpy as np
import pytest
import torch

import shapematch as sm
import shapematch.torch as smt
from reference import adversarial, rotation, with_singular_values
from shapematch.torch import _ops

mp = mpmath.mp
EPS = {torch.float32: float(np.finfo(np.float32).eps), torch.float64: float(np.finfo(float).eps)}


@pytest.fixture(params=["core", "torch-ops"])
def path(request, monkeypatch):
    if request.param == "torch-ops":
        monkeypatch.setattr(_ops, "uses_core", lambda t: False)
    return request.param


# ---------------------------------------------------------------------------------------
# The exact reference: the optimum in 60 digits, and its directional derivatives by central
# differences with a step of 1e-20 (truncation ~1e-40, rounding ~1e-40).


def exact_align(x, y, w, scale: bool, reflection: bool):
    """(R, t, c, e) of the exact optimum for mp matrices x, y (n × d) and mp weights."""
    n, d = x.rows, x.cols
    total = sum(w)
    xc = [sum(w[i] * x[i, k] for i in range(n)) / total for k in range(d)]
    yc = [sum(w[i] * y[i, k] for i in range(n)) / total for k in range(d)]
    xs = mp.matrix(n, d)
    ys = mp.matrix(n, d)
    for i in range(n):
        for k in range(d):
            xs[i, k] = x[i, k] - xc[k]
            ys[i, k] = y[i, k] - yc[k]
    h = mp.matrix(d, d)
    for a in range(d):
        for b in range(d):
            h[a, b] = sum(w[i] * xs[i, a] * ys[i, b] for i in range(n))
    u, sig, vt = mp.svd_r(h)
    v, ut = vt.T, u.T
    sign = 1 if reflection else (mp.sign(mp.det(v * ut)) or 1)
    fix = mp.eye(d)
    fix[d - 1, d - 1] = sign
    r = v * fix * ut
    trace = sum(sig[k] for k in range(d - 1)) + sign * sig[d - 1]
    sx = sum(w[i] * sum(xs[i, k] ** 2 for k in range(d)) for i in range(n))
    c = trace / sx if scale else mp.mpf(1)
    e2 = mp.mpf(0)
    for i in range(n):
        px = r * mp.matrix([xs[i, k] for k in range(d)])
        e2 += w[i] * sum((ys[i, k] - c * px[k]) ** 2 for k in range(d))
    rx = r * mp.matrix(xc)
    t = [yc[k] - c * rx[k] for k in range(d)]
    return r, t, c, mp.sqrt(e2 / total)


def exact_directional(x, y, w, du, coefs, scale=False, reflection=False):
    """d/dh at 0 of L(x + h dx, y + h dy, w + h dw), L = ⟨G, R⟩ + ⟨g, t⟩ + a c + b e."""
    with mp.workdps(60):
        step = mp.mpf("1e-20")
        gr, gt, gc, ge = coefs
        n, d = x.shape

        def loss(s):
            xm = mp.matrix(
                [[mp.mpf(x[i, k]) + s * du[0][i, k] for k in range(d)] for i in range(n)]
            )
            ym = mp.matrix(
                [[mp.mpf(y[i, k]) + s * du[1][i, k] for k in range(d)] for i in range(n)]
            )
            wm = [mp.mpf(w[i]) + s * du[2][i] for i in range(n)]
            r, t, c, e = exact_align(xm, ym, wm, scale, reflection)
            val = sum(gr[a, b] * r[a, b] for a in range(d) for b in range(d))
            return val + sum(gt[k] * t[k] for k in range(d)) + gc * c + ge * e

        return float((loss(step) - loss(-step)) / (2 * step))


def our_directional(x, y, w, du, coefs, scale=False, reflection=False):
    """The same from smt.align's backward, in float64; also the fit, and Σ |∂L/∂uᵢ duᵢ|, the
    scale of the derivative's own rounding."""
    xt, yt, wt = (torch.tensor(a, requires_grad=True) for a in (x, y, w))
    fit = smt.align(xt, yt, weights=wt, scale=scale, reflection=reflection)
    gr, gt, gc, ge = (torch.tensor(np.asarray(c, dtype=float)) for c in coefs)
    loss = (fit.rotation * gr).sum() + (fit.translation * gt).sum() + fit.scale * gc
    (loss + fit.rmsd * ge).backward()
    grads = (xt.grad, yt.grad, wt.grad)
    assert all(torch.isfinite(g).all() for g in grads)
    products = [g.double() * torch.tensor(u) for g, u in zip(grads, du)]
    size = float(sum(p.abs().sum() for p in products))
    return float(sum(p.sum() for p in products)), fit, size


def whitened(d: int) -> np.ndarray:
    """±eᵢ: centred, Σ x xᵀ = 2I, so that targets A x give H = 2Aᵀ."""
    return np.concatenate([np.eye(d), -np.eye(d)])


def sigmas(x, y, w):
    """The singular values of H (float64 LAPACK) and sign det(V Uᵀ)."""
    w = np.ones(len(x)) if w is None else w
    xc = x - np.average(x, axis=0, weights=w)
    yc = y - np.average(y, axis=0, weights=w)
    u, s, vt = np.linalg.svd((w[:, None] * xc).T @ yc)
    return s, np.sign(np.linalg.det(u) * np.linalg.det(vt))


def gradient_cases():
    """(name, x, y, w, uses_rmsd, kappa) of classes where every derivative exists."""
    rng = np.random.default_rng(7)
    out = []
    for d in (2, 3):
        x = rng.standard_normal((7, d))
        y = x @ rotation(d, rng).T + 0.3 * rng.standard_normal((7, d)) + 2.0
        out.append((f"random{d}", x, y, rng.random(7) + 0.1, True))
        w0 = rng.random(7) + 0.1
        w0[[1, 4]] = 0.0
        out.append((f"zero_weights{d}", x, y, w0, True))
        out.append((f"far_offsets{d}", x + 1e6, y - 3e6, np.ones(7), True))
        for s in (1e-30, 1e30):
            out.append((f"scaled{d}_{s:g}", x * s, y * s, np.ones(7), True))
        e = whitened(d)
        sing = {2: [[1.0, 1.0], [1.0, 1e-3], [1.0, -1e-3]], 3: [[1, 1, 1], [2, 1, 1]]}[d]
        if d == 3:
            sing += [[1.0, 0.5, 1e-3], [1.0, 0.5, -1e-3], [1.0, 0.5, 0.0]]
        for sv in sing:
            a = with_singular_values(sv, rng)
            y2 = e @ a.T + rng.standard_normal(d)
            exact_fit = len(set(np.abs(sv))) == 1  # A orthogonal: the target fits exactly
            out.append((f"spectrum{d}_{sv}", e + 0.0, y2, np.ones(2 * d), not exact_fit))
        # An exact fit has rmsd 0, where the RMSD is not differentiable: the loss leaves it out.
        r = rotation(d, rng)
        out.append((f"repeated_exact{d}", e * 1.0, e @ r.T + 1.0, np.ones(2 * d), False))
    x = rng.standard_normal((6, 3))
    x[:, 2] = 0
    y = x @ rotation(3, rng).T + 0.1 * rng.standard_normal((6, 3))
    out.append(("planar", x, y, np.ones(6), True))
    return out


@pytest.mark.parametrize("case", gradient_cases(), ids=lambda c: c[0])
@pytest.mark.parametrize("options", [{}, {"scale": True}, {"reflection": True}], ids=str)
def test_gradients_are_the_exact_derivatives(path, case, options):
    name, x, y, w, uses_rmsd = case
    rng = np.random.default_rng(abs(hash(name)) % 2**32)
    d = x.shape[1]
    spread = float(np.abs(x - x.mean(0)).max())
    du = (
        spread * rng.standard_normal(x.shape),
        spread * rng.standard_normal(y.shape),
        rng.standard_normal(w.shape) * (w > 0),  # zero weights stay at the boundary
    )
    s = 1 / spread  # the loss's terms each O(1)
    coefs = (rng.standard_normal((d, d)), s * rng.standard_normal(d), rng.standard_normal(), 0.0)
    if uses_rmsd:
        coefs = (*coefs[:3], s * rng.standard_normal())
    ours, fit, _ = our_directional(x, y, w, du, coefs, **options)
    sig, sign = sigmas(x, y, w)
    if options.get("reflection") and sig[-1] <= 1e-12 * sig[0]:
        # A singular H with reflections allowed: the fit and its mirror are both optimal,
        # the derivative does not exist (the gradient is the chosen branch's, finite).
        assert bool(fit.degenerate)
        return
    exact = exact_directional(x, y, w, du, coefs, **options)
    kappa = sig[0] / (sig[-2] + (sig[-1] if options.get("reflection") else sign * sig[-1]))
    # The centring's rounding: offsets far from the spread cost their ratio in digits.
    offset = (np.abs(np.average(x, 0, w)).max() + np.abs(np.average(y, 0, w)).max()) / spread
    tol = 1e3 * EPS[torch.float64] * kappa**2 * (1 + abs(exact)) * (1 + offset)
    assert abs(ours - exact) <= tol, f"{name}: {ours} vs exact {exact} (κ {kappa:.3g})"
    assert not bool(fit.degenerate)


def test_gradcheck_every_op(path):
    rng = np.random.default_rng(3)
    x = torch.tensor(rng.standard_normal((3, 6, 3)), requires_grad=True)
    y = torch.tensor(rng.standard_normal((6, 3)), requires_grad=True)
    w = torch.tensor(rng.random((3, 6)) + 0.1, requires_grad=True)

    def fields(x, y, w):
        f = smt.align(x, y, weights=w, scale=True)
        return f.rotation, f.translation, f.scale, f.rmsd

    assert torch.autograd.gradcheck(fields, (x, y, w))
    assert torch.autograd.gradcheck(lambda x, y: smt.rmsd(x, y), (x, y))
    # The polar factors; at repeated singular values, the gauge-invariant U diag(S) Vᵀ = A
    # and R = U Vᵀ are differentiable though U and V are not unique.
    for sv in ([3.0, 2.0, 1.0], [2.0, 2.0, 1.0], [1.0, 1.0, 1.0], [2.0, 1.0, -0.5]):
        a = torch.tensor(with_singular_values(sv, rng), requires_grad=True)
        assert torch.autograd.gradcheck(lambda a: tuple(smt.polar(a)), (a,))
        assert torch.autograd.gradcheck(lambda a: smt.polar(a)[0] @ smt.polar(a)[1], (a,))


# ---------------------------------------------------------------------------------------
# Values


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("d", [2, 3])
@pytest.mark.parametrize("options", [{}, {"scale": True}, {"reflection": True}], ids=str)
def test_values_are_the_numpy_apis(path, dtype, d, options):
    rng = np.random.default_rng(d)
    x = rng.standard_normal((4, 5, 9, d))
    y = rng.standard_normal((5, 9, d))
    w = rng.random((4, 1, 9)) + 0.05
    ref = sm.align(x, y, weights=w, **options)
    got = smt.align(
        *(torch.tensor(a, dtype=dtype) for a in (x, y)),
        weights=torch.tensor(w, dtype=dtype),
        **options,
    )
    tol = 1e3 * EPS[dtype]
    for name in ("rotation", "translation", "scale", "rmsd"):
        g = getattr(got, name)
        assert g.dtype == dtype and g.shape == getattr(ref, name).shape
        np.testing.assert_allclose(g.double().numpy(), getattr(ref, name), atol=tol, err_msg=name)
    np.testing.assert_array_equal(got.rank.numpy(), ref.rank)
    e = smt.rmsd(
        torch.tensor(x, dtype=dtype),
        torch.tensor(y, dtype=dtype),
        weights=torch.tensor(w, dtype=dtype),
        **options,
    )
    np.testing.assert_allclose(e.double().numpy(), ref.rmsd, atol=tol)
    a = rng.standard_normal((2, 3, d, d))
    r, s = smt.polar(torch.tensor(a, dtype=dtype))
    rr, ss = sm.polar(a)
    np.testing.assert_allclose(r.double().numpy(), rr, atol=tol)
    np.testing.assert_allclose(s.double().numpy(), ss, atol=tol)


def exactly_centred(p: np.ndarray) -> np.ndarray:
    """The points less their exact centroid, rounded once to float64."""
    q = [[Fraction(float(v)) for v in row] for row in p]
    c = [sum(col) / len(q) for col in zip(*q)]
    return np.array([[float(v - m) for v, m in zip(row, c)] for row in q])


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
@pytest.mark.parametrize("d", [2, 3])
def test_numeric_classes_against_the_exact_reference(path, dtype, d):
    """tests/test_ranges.py's classes (offsets to 2⁴⁰ of the spread, 2¹⁶ in float32, scales
    over the dtype's range) against its exact (rational, 60-digit) fit: the values within
    the guarantees the NumPy API states, and the RMSD's gradient within
    ‖ḡ − g‖ ≤ 100 ε (κ + 1) (ρ / rmsd) ‖g‖ of g = −c wᵢ Rᵀρᵢ / (W rmsd) and wᵢ ρᵢ / (W rmsd)
    (ρᵢ = y′ᵢ − c R x′ᵢ from the exact fit); finite everywhere."""
    from test_rmsd_matrix import range_classes

    ranges = pytest.importorskip("test_ranges")
    eps, bound = ranges.EPS[dtype], ranges.BOUND
    for label, frames in range_classes(dtype, d):
        tgt = torch.tensor(frames[0], requires_grad=True)
        for k in range(1, len(frames)):
            src = torch.tensor(frames[k], requires_grad=True)
            for scale in (False, True):
                what = f"{label} frame {k} scale={scale}"
                r_ex, t_ex, c_ex, e_ex, kappa, rho, ns, nt, rms_s = ranges.exact_fit(
                    frames[k], frames[0], None, scale
                )
                fit = smt.align(src.detach(), tgt.detach(), scale=scale)
                want_dtype = torch.float32 if dtype == np.float32 else torch.float64
                assert fit.rotation.dtype == want_dtype, what
                if np.isfinite(kappa) and int(fit.rank) >= d - 1:
                    r_err = np.abs(fit.rotation.double().numpy() - r_ex).max()
                    assert r_err <= bound * eps * kappa, f"{what}: R off by {r_err / eps:.3g} ε"
                    c_err = abs(float(fit.scale) - c_ex)
                    assert c_err <= bound * eps * kappa * c_ex, f"{what}: c off by {c_err:.3g}"
                    t_tol = bound * eps * (nt + c_ex * ns + kappa * c_ex * rms_s) * np.sqrt(d)
                    t_err = np.abs(fit.translation.double().numpy() - t_ex).max()
                    assert t_err <= t_tol, f"{what}: t off by {t_err:.3g} > {t_tol:.3g}"
                e = smt.rmsd(src, tgt, scale=scale)
                e_err = abs(float(e) - e_ex)
                assert e_err <= bound * eps * rho, f"{what}: rmsd off by {e_err / eps / rho:.3g} ερ"
                gs, gt = torch.autograd.grad(e, (src, tgt))
                assert torch.isfinite(gs).all() and torch.isfinite(gt).all(), f"{what}: {gs} {gt}"
                if not (np.isfinite(kappa) and e_ex > 1e-3 * rho):
                    continue  # the direction of a near-zero residual is rounding's
                xs, ys = exactly_centred(frames[k]), exactly_centred(frames[0])
                res = ys - c_ex * xs @ r_ex.T
                n = len(xs)
                for got, want in ((gs, -c_ex * res @ r_ex / (n * e_ex)), (gt, res / (n * e_ex))):
                    err = np.linalg.norm(got.double().numpy() - want) / np.linalg.norm(want)
                    tol = bound * eps * (kappa + 1) * rho / e_ex
                    assert err <= tol, f"{what}: gradient off by {err / eps:.3g} ε (tol {tol:.3g})"


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
@pytest.mark.parametrize("d", [2, 3])
def test_alignment_gradients_over_the_numeric_classes(path, dtype, d):
    """The rotation's, translation's, scale's and RMSD's gradients over tests/test_ranges.py's
    classes (offsets to 2⁴⁰ of the spread, scales over the whole range): a directional
    derivative against the exact fit's in 60 digits, within 1e3 ε κ² (1 + Σ |∂L/∂uᵢ duᵢ|),
    the loss's terms each O(1) (a far offset makes its products large, their sum not)."""
    from test_rmsd_matrix import range_classes

    rng = np.random.default_rng(d)
    for label, frames in range_classes(dtype, d):
        y = frames[0].astype(np.float64)
        spread = float(np.abs(y - y.mean(0)).max())
        for k in (1, 2, 3):
            x = frames[k].astype(np.float64)
            w = np.ones(len(x))
            du = (spread * rng.standard_normal(x.shape), spread * rng.standard_normal(x.shape))
            du = (*du, rng.standard_normal(w.shape))
            for scale in (False, True):
                c = (rng.standard_normal((d, d)), rng.standard_normal(d) / spread)
                # Frame 1 fits exactly (rmsd 0, where the RMSD is not differentiable).
                c = (*c, rng.standard_normal(), 0.0 if k == 1 else rng.standard_normal() / spread)
                ours, _, size = our_directional(
                    frames[k], frames[0], w.astype(dtype), du, c, scale=scale
                )
                exact = exact_directional(x, y, w, du, c, scale=scale)
                sig, sign = sigmas(x / spread, y / spread, w)
                kappa = sig[0] / (sig[-2] + sign * sig[-1])
                tol = 1e3 * EPS[torch.float32 if dtype == np.float32 else torch.float64]
                tol *= kappa**2 * (1 + size)
                assert abs(ours - exact) <= tol, (
                    f"{label} frame {k} scale={scale}: {ours} vs {exact} "
                    f"({abs(ours - exact) / tol * 1e3:.3g} of 1e3)"
                )


def degenerate_cases():
    rng = np.random.default_rng(11)
    t = np.arange(5.0)
    direction = np.array([1.0, 2.0, 2.0]) / 3
    line = np.outer(t, direction)
    # Targets on a line too, unevenly spaced so that the RMSD is not 0.
    stretched = np.outer(t**1.5, rotation(3, rng) @ direction) + 1.0
    e3, e2 = whitened(3), whitened(2)
    return [
        ("collinear3", line, stretched),
        ("antiparallel_collinear3", line, -np.outer(t**1.5, direction) + 2.0),
        ("coincident_source", np.zeros((4, 3)) + 1.0, rng.standard_normal((4, 3))),
        ("coincident_target", rng.standard_normal((4, 3)), np.zeros((4, 3))),
        ("reflection_sigma2_eq_sigma3", e3 * 1.0, e3 * [2.0, 1.0, -1.0]),
        ("reflected_rotation", e3 * 1.0, e3 @ (rotation(3, rng) @ np.diag([1.0, 1.0, -1.0])).T),
        ("reflection2", e2 * 1.0, e2 @ (rotation(2, rng) @ np.diag([1.0, -1.0])).T + 3.0),
    ]


@pytest.mark.parametrize("case", degenerate_cases(), ids=lambda c: c[0])
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_degenerate_inputs_give_finite_gradients_and_the_mask(path, case, dtype):
    name, x, y = case
    d = x.shape[1]
    s, sign = sigmas(x, y, None)
    expected = s[-2] + sign * s[-1] <= d * EPS[dtype] * s[0] + 1e-12 * s[0]
    assert expected, name  # every class here is degenerate by the rule
    xt = torch.tensor(x, dtype=dtype, requires_grad=True)
    yt = torch.tensor(y, dtype=dtype, requires_grad=True)
    fit = smt.align(xt, yt, scale=True)
    assert bool(fit.degenerate)
    g = torch.Generator().manual_seed(0)
    loss = sum((f * torch.randn(f.shape, generator=g, dtype=dtype)).sum() for f in fit[:4])
    loss.backward()
    for t in (*fit[:4], xt.grad, yt.grad):
        assert torch.isfinite(t).all(), name
    # On a line the RMSD's gradient in the target exists — R x′ is unique even where R is
    # not — and is the exact one.
    if dtype == torch.float64 and "collinear" in name:
        rng = np.random.default_rng(1)
        du = (np.zeros_like(x), rng.standard_normal(y.shape), np.zeros(len(x)))
        coefs = (np.zeros((d, d)), np.zeros(d), 0.0, 1.0)
        ours = our_directional(x, y, np.ones(len(x)), du, coefs)[0]
        exact = exact_directional(x, y, np.ones(len(x)), du, coefs)
        if abs(exact) > 1e-12:
            assert abs(ours - exact) <= 1e-9 * (1 + abs(exact)), name


def test_degenerate_rule_keeps_the_determined_derivatives():
    """Collinear points onto the same line turned by 30° about e₃: the turn about the line is
    not determined (its pair is cut), the line's own direction is. R e₁ is the target line's
    direction for every admissible R, so its angle θ has an exact gradient in the target:
    moving yᵢ by δ along the line's in-plane normal turns the line by δ tᵢ / Σ tⱼ² (tᵢ the
    points' positions along it), and moving it along e₃ leaves θ unchanged to first order."""
    c, s = np.cos(np.pi / 6), np.sin(np.pi / 6)
    t = np.arange(-2.0, 3.0)
    x = np.outer(t, [1.0, 0, 0])
    y = np.outer(t, [c, s, 0])
    yt = torch.tensor(y, requires_grad=True)
    fit = smt.align(torch.tensor(x), yt)
    assert bool(fit.degenerate) and int(fit.rank) == 1
    torch.atan2(fit.rotation[1, 0], fit.rotation[0, 0]).backward()
    normal = np.array([-s, c, 0.0])
    expected = np.outer(t / (t @ t), normal)
    np.testing.assert_allclose(yt.grad.numpy(), expected, atol=1e-12)


# ---------------------------------------------------------------------------------------
# No NaN or Inf over the adversarial classes


def adversarial_pairs(d: int, dtype: torch.dtype):
    """Point sets whose H is each adversarial matrix of the accuracy contract (targets A x
    of the whitened ±eᵢ), at the dtype's extreme scales, with a far offset."""
    rng = np.random.default_rng(5)
    eps = EPS[dtype]
    big = 1e30 if dtype == torch.float32 else 1e300
    e = whitened(d)
    for name, a in adversarial(d, eps, rng):
        for s in (1.0, 1e-30, big**0.25):
            yield f"{name}@{s:g}", s * e, s * (e @ a.T) + 1e3 * s


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("d", [2, 3])
@pytest.mark.parametrize("options", [{}, {"scale": True}, {"reflection": True}], ids=str)
def test_no_nan_or_inf_over_the_adversarial_classes(path, dtype, d, options):
    cases = list(adversarial_pairs(d, dtype))
    x = torch.tensor(np.stack([c[1] for c in cases]), dtype=dtype, requires_grad=True)
    y = torch.tensor(np.stack([c[2] for c in cases]), dtype=dtype, requires_grad=True)
    w = torch.ones(x.shape[:-1], dtype=dtype, requires_grad=True)
    fit = smt.align(x, y, weights=w, **options)
    g = torch.Generator().manual_seed(1)
    loss = sum((f * torch.randn(f.shape, generator=g, dtype=dtype)).sum() for f in fit[:4])
    (loss + smt.rmsd(x, y, weights=w, **options).sum()).backward()
    for label, t in [
        *zip(("rotation", "translation", "scale", "rmsd"), fit[:4]),
        ("∂x", x.grad),
        ("∂y", y.grad),
        ("∂w", w.grad),
    ]:
        bad = ~torch.isfinite(t).reshape(len(cases), -1).all(-1)
        assert not bad.any(), f"{label} not finite for {[cases[i][0] for i in np.flatnonzero(bad)]}"
    mats = np.stack([a for _, a in adversarial(d, EPS[dtype], np.random.default_rng(2))])
    for s in (1.0, 1e-30, (1e30 if dtype == torch.float32 else 1e300) ** 0.5):
        a = torch.tensor(s * mats, dtype=dtype, requires_grad=True)
        r, st = smt.polar(a)
        ((r * torch.randn(r.shape, generator=g, dtype=dtype)).sum() + (st * st).sum()).backward()
        assert torch.isfinite(r).all() and torch.isfinite(st).all() and torch.isfinite(a.grad).all()


def test_polar_of_non_finite_matrices_is_nan_for_those_only(path):
    a = torch.tensor(
        [[[1.0, 2.0], [3.0, 4.0]], [[np.nan, 0.0], [0.0, 1.0]], [[np.inf, 0.0], [0.0, 1.0]]]
    )
    r, s = smt.polar(a)
    assert torch.isnan(r[1:]).all() and torch.isnan(s[1:]).all()
    np.testing.assert_allclose(r[0].numpy(), sm.polar(a[0].numpy()).rotation, atol=1e-6)


# ---------------------------------------------------------------------------------------
# Shapes, layouts and broadcasting


def test_a_shared_reference_gets_the_summed_gradient(path):
    rng = np.random.default_rng(4)
    frames = torch.tensor(rng.standard_normal((6, 10, 3)), requires_grad=True)
    ref = torch.tensor(rng.standard_normal((10, 3)), requires_grad=True)
    w = torch.tensor(rng.random(10) + 0.1, requires_grad=True)
    smt.rmsd(frames, ref, weights=w).sum().backward()
    one_by_one = [
        torch.autograd.grad(smt.rmsd(frames[i], ref, weights=w), (ref, w)) for i in range(6)
    ]
    np.testing.assert_allclose(ref.grad.numpy(), sum(g[0] for g in one_by_one).numpy(), atol=1e-12)
    np.testing.assert_allclose(w.grad.numpy(), sum(g[1] for g in one_by_one).numpy(), atol=1e-12)
    assert ref.grad.shape == ref.shape and w.grad.shape == w.shape
    # The whole alignment's gradient, the same way (the core sums the shared inputs' terms).
    g = torch.Generator().manual_seed(2)
    coefs = [torch.randn(s, generator=g, dtype=torch.float64) for s in [(6, 3, 3), (6, 3), (6,)]]

    def loss(f, i=slice(None)):
        fields = (f.rotation, f.translation, f.scale)
        return sum((c[i] * x).sum() for c, x in zip(coefs, fields)) + f.rmsd.sum()

    ref.grad = w.grad = None
    loss(smt.align(frames, ref, weights=w, scale=True)).backward()
    one_by_one = [
        torch.autograd.grad(loss(smt.align(frames[i], ref, weights=w, scale=True), i), (ref, w))
        for i in range(6)
    ]
    np.testing.assert_allclose(ref.grad.numpy(), sum(g[0] for g in one_by_one).numpy(), atol=1e-12)
    np.testing.assert_allclose(w.grad.numpy(), sum(g[1] for g in one_by_one).numpy(), atol=1e-12)


def _views(data: np.ndarray):
    """The same values as non-contiguous tensors: a slice of a wider tensor, the transpose of
    a transposed copy, every other item of a longer one, and a stride-0 expansion."""
    wide = torch.zeros(*data.shape[:-1], data.shape[-1] + 2, dtype=torch.float64)
    wide[..., 1:-1] = torch.tensor(data)
    yield "sliced", wide[..., 1:-1]
    axes = tuple(range(data.ndim))[::-1]
    yield "transposed", torch.tensor(data.transpose(axes).copy()).permute(axes)
    spaced = torch.zeros(2 * data.shape[0], *data.shape[1:], dtype=torch.float64)
    spaced[::2] = torch.tensor(data)
    yield "strided", spaced[::2]
    yield "expanded", torch.tensor(data[:1]).expand(data.shape)


#: Each public function on one batched input: (the input, the call, its outputs to compare).
LAYOUT_CALLS = {
    "align": lambda x, ref: (lambda f: (f.rotation, f.translation, f.rmsd))(smt.align(x, ref)),
    "rmsd": lambda x, ref: (smt.rmsd(x, ref, weights=torch.ones(8, dtype=x.dtype)),),
    "polar": lambda x, ref: tuple(smt.polar(x[:, :3])),
    # Losses that do not depend on the factors' signs, which may follow the layout's rounding.
    "svd": lambda x, ref: (lambda f: (f.S, f.U @ f.Vh))(smt.svd(x[:, 2:5])),
    "eigh": lambda x, ref: (lambda f: (f.eigenvalues,))(smt.eigh(x[:, 3:6])),
}


def test_every_public_function_has_a_layout_case():
    functions = {n for n in smt.__all__ if callable(getattr(smt, n)) and n[0].islower()}
    assert functions == set(LAYOUT_CALLS)


@pytest.mark.parametrize("name", sorted(LAYOUT_CALLS))
def test_every_layout_gives_the_contiguous_result(path, name):
    """Values and gradients of every view equal those of a contiguous copy."""
    call = LAYOUT_CALLS[name]
    rng = np.random.default_rng(6)
    data = rng.standard_normal((3, 8, 3))
    ref = torch.tensor(rng.standard_normal((8, 3)))
    for label, view in _views(data):
        assert not view.is_contiguous(), label
        copy = view.contiguous().requires_grad_()
        leaf = view.detach().requires_grad_()  # keeps the layout
        for target in (ref, ref.expand(3, 8, 3)):
            got, want = call(leaf, target), call(copy, target)
            for g, w in zip(got, want):
                torch.testing.assert_close(g, w, rtol=0, atol=0, msg=f"{name} {label}")
            leaf.grad = copy.grad = None
            sum(o.sum() for o in got).backward()
            sum(o.sum() for o in want).backward()
            torch.testing.assert_close(leaf.grad, copy.grad, rtol=0, atol=0, msg=label)


def test_batch_shapes_broadcast_as_numpys(path):
    rng = np.random.default_rng(8)
    x = rng.standard_normal((2, 1, 6, 3))
    y = rng.standard_normal((4, 6, 3))
    w = rng.random((4, 6)) + 0.1
    got = smt.align(torch.tensor(x), torch.tensor(y), weights=torch.tensor(w))
    ref = sm.align(x, y, weights=w)
    assert got.rotation.shape == (2, 4, 3, 3) and got.rank.shape == (2, 4)
    np.testing.assert_allclose(got.rotation.numpy(), ref.rotation, atol=1e-12)
    one = smt.align(torch.tensor(x[0, 0]), torch.tensor(y[0]))
    assert one.rotation.shape == (3, 3) and one.rmsd.shape == () and one.degenerate.shape == ()
    # Gradients of broadcast inputs: those of materialised copies, summed back.
    leaves = [torch.tensor(a, requires_grad=True) for a in (x, y, w)]
    copies = [
        leaves[0].detach().expand(2, 4, 6, 3).clone().requires_grad_(),
        leaves[1].detach().expand(2, 4, 6, 3).clone().requires_grad_(),
        leaves[2].detach().expand(2, 4, 6).clone().requires_grad_(),
    ]
    g = torch.Generator().manual_seed(3)
    coefs = [torch.randn(s, generator=g, dtype=torch.float64) for s in [(2, 4, 3, 3), (2, 4)]]
    for inputs in (leaves, copies):
        f = smt.align(inputs[0], inputs[1], weights=inputs[2], scale=True)
        e = smt.rmsd(inputs[0], inputs[1], weights=inputs[2])
        ((coefs[0] * f.rotation).sum() + (coefs[1] * (f.rmsd + e)).sum()).backward()
    for leaf, copy in zip(leaves, copies):
        np.testing.assert_allclose(
            leaf.grad.numpy(), copy.grad.sum_to_size(leaf.shape).numpy(), atol=1e-12
        )


# ---------------------------------------------------------------------------------------
# dtypes, devices, errors


def test_dtypes_follow_the_numpy_promotion_and_low_precision_computes_in_float32(path):
    rng = np.random.default_rng(9)
    x = torch.tensor(rng.standard_normal((5, 3)))
    y = torch.tensor(rng.standard_normal((5, 3)))
    assert smt.rmsd(x.float(), y).dtype == torch.float64
    assert smt.rmsd(x.float(), y.float()).dtype == torch.float32
    assert smt.rmsd(x.to(torch.int64), y.to(torch.int64)).dtype == torch.float64
    for low in (torch.float16, torch.bfloat16):
        xl = x.to(low).requires_grad_()
        e = smt.rmsd(xl, y.to(low))
        assert e.dtype == low
        expected = float(sm.rmsd(xl.detach().float().numpy(), y.to(low).float().numpy()))
        assert abs(float(e) - expected) <= 1e-2 * expected  # one rounding to the low dtype
        e.backward()
        assert xl.grad.dtype == low and torch.isfinite(xl.grad.float()).all()
        r, _ = smt.polar(x[:3].to(low))
        assert r.dtype == low
    with torch.autocast("cpu", dtype=torch.bfloat16):
        xa = x.float().requires_grad_()
        e = smt.rmsd(xa @ torch.eye(3), y.float())
        e.backward()
    assert torch.isfinite(xa.grad).all()
    assert abs(float(e) - float(sm.rmsd(x.numpy(), y.numpy()))) < 0.05


def test_bad_inputs_are_refused_naming_the_problem(path):
    x = torch.randn(2, 5, 3)
    y = torch.randn(5, 3)
    cases = [
        (
            lambda: smt.align(torch.randn(5, 4), torch.randn(5, 4)),
            "shape (..., n, 2) or (..., n, 3)",
        ),
        (lambda: smt.align(x, torch.randn(6, 3)), "same number of points"),
        (lambda: smt.align(torch.randn(3, 5, 3), torch.randn(2, 5, 3)), "do not broadcast"),
        (lambda: smt.align(torch.zeros(0, 3), torch.zeros(0, 3)), "no points"),
        (lambda: smt.align(x, y, weights=torch.ones(4)), "weights must have shape"),
        (lambda: smt.align(x, y, weights=-torch.ones(5)), "weights[0] is negative"),
        (lambda: smt.align(x, y, weights=torch.zeros(5)), "weights are all zero"),
        (
            lambda: smt.align(x, y, weights=torch.ones(2, 5) * torch.tensor([[1.0], [0.0]])),
            "weights[1] are all zero",
        ),
        (
            lambda: smt.align(
                x.index_put((torch.tensor([1]), torch.tensor([3])), torch.tensor(float("nan"))), y
            ),
            "source[1, 3]: point is NaN",
        ),
        (
            lambda: smt.rmsd(x, y.index_put((torch.tensor([2]),), torch.tensor(float("inf")))),
            "target[2]: point is NaN",
        ),
        (lambda: smt.align(x.to(torch.complex64), y), "must be real"),
        (lambda: smt.align(x, y.to("meta")), "one device"),
        (lambda: smt.polar(torch.randn(4, 4)), "(..., 2, 2) or (..., 3, 3)"),
    ]
    for call, message in cases:
        with pytest.raises(ValueError) as info:
            call()
        assert message in str(info.value), (message, str(info.value))


def test_second_derivatives_are_refused():
    x = torch.randn(6, 3, dtype=torch.float64, requires_grad=True)
    y = torch.randn(6, 3, dtype=torch.float64)
    for loss in (smt.rmsd(x, y), smt.align(x, y).rotation.sum(), smt.polar(x[:3]).rotation.sum()):
        with pytest.raises(RuntimeError, match="first derivatives only"):
            torch.autograd.grad(loss, x, create_graph=True)


# ---------------------------------------------------------------------------------------
# torch.library, torch.compile, vmap


def test_the_operators_pass_opcheck(path):
    g = torch.Generator().manual_seed(3)
    x = torch.randn(4, 6, 3, generator=g, dtype=torch.float64, requires_grad=True)
    y = torch.randn(6, 3, generator=g, dtype=torch.float64, requires_grad=True)
    w = (torch.rand(4, 6, generator=g, dtype=torch.float64) + 0.1).requires_grad_()
    for op, args in [
        (_ops.align_op, (x, y, w, True, False)),
        (_ops.align_op, (x.float(), y.float(), None, False, True)),
        (_ops.rmsd_op, (x, y, None, False, False)),
        (_ops.polar_op, (torch.randn(5, 3, 3, generator=g, requires_grad=True),)),
        (_ops.polar_op, (torch.randn(2, 2, generator=g, dtype=torch.float64, requires_grad=True),)),
    ]:
        result = torch.library.opcheck(op, args)
        assert set(result.values()) == {"SUCCESS"}, result


def test_a_training_step_compiles_with_fullgraph(path):
    g = torch.Generator().manual_seed(4)
    ref = torch.randn(12, 3, generator=g)
    x = torch.randn(3, 12, 3, generator=g, requires_grad=True)

    def step(x):
        fit = smt.align(x, ref, scale=True)
        polar = smt.polar(fit.rotation + 0.1)
        return smt.rmsd(x, ref).sum() + fit.translation.square().sum() + polar.stretch.sum()

    compiled = torch.compile(step, fullgraph=True, backend="aot_eager")
    compiled(x).backward()
    g_compiled = x.grad.clone()
    x.grad = None
    step(x).backward()
    torch.testing.assert_close(g_compiled, x.grad)


def test_vmap_over_rmsd_align_and_polar(path):
    g = torch.Generator().manual_seed(5)
    x = torch.randn(4, 5, 7, 3, generator=g, dtype=torch.float64)
    y = torch.randn(5, 7, 3, generator=g, dtype=torch.float64)
    w = torch.rand(4, 7, generator=g, dtype=torch.float64) + 0.1
    mapped = torch.func.vmap(lambda x, w: smt.rmsd(x, y, weights=w))(x, w)
    looped = torch.stack([smt.rmsd(x[i], y, weights=w[i]) for i in range(4)])
    torch.testing.assert_close(mapped, looped)
    y4 = torch.randn(4, 7, 3, generator=g, dtype=torch.float64)
    mapped = torch.func.vmap(lambda x: smt.align(x, y4).rotation, in_dims=1)(x)
    torch.testing.assert_close(mapped, smt.align(x, y4[:, None]).rotation.movedim(1, 0))
    a = torch.randn(3, 4, 3, 3, generator=g, dtype=torch.float64)
    mapped = torch.func.vmap(lambda a: smt.polar(a).rotation, in_dims=1)(a)
    torch.testing.assert_close(mapped, smt.polar(a).rotation.movedim(1, 0))


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_cuda_tensors_match_the_core_on_cpu(dtype):
    """CUDA tensors take the batched torch operations: values and gradients of every function
    on the device, against the core's on the same values on CPU."""
    g = torch.Generator().manual_seed(8)
    x = torch.randn(6, 9, 3, generator=g, dtype=torch.float64)
    turn = torch.linalg.qr(torch.randn(3, 3, generator=g, dtype=torch.float64))[0]
    y = x @ turn + 0.3 * torch.randn(6, 9, 3, generator=g, dtype=torch.float64) + 0.1
    w = torch.rand(6, 9, generator=g, dtype=torch.float64) + 0.1
    a = torch.randn(6, 3, 3, generator=g, dtype=torch.float64)
    tol = {"atol": 1e3 * EPS[dtype], "rtol": 1e3 * EPS[dtype]}

    def run(device):
        xs, ys, ws, am = (t.to(device=device, dtype=dtype).requires_grad_() for t in (x, y, w, a))
        fit = smt.align(xs, ys, weights=ws, scale=True)
        r, s = smt.polar(am)
        u, sv, vh = smt.svd(am)
        lam = smt.eigh(am).eigenvalues
        outs = [*fit[:4], smt.rmsd(xs, ys, weights=ws), r, s, u @ vh, sv, lam]
        assert all(o.device.type == torch.device(device).type for o in outs)
        loss = sum((o * (k + 1)).sum() for k, o in enumerate(outs))
        grads = torch.autograd.grad(loss, (xs, ys, ws, am))
        return [o.detach().cpu() for o in (*outs, *grads)], fit.degenerate.cpu()

    got, mask = run("cuda")
    want, want_mask = run("cpu")
    for k, (gv, wv) in enumerate(zip(got, want)):
        torch.testing.assert_close(gv, wv, **tol, msg=lambda m, k=k: f"output {k}: {m}")
    assert torch.equal(mask, want_mask)
