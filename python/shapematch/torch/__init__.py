"""shapematch on PyTorch tensors, differentiable: ``import shapematch.torch as smt``.

:func:`rmsd`, :func:`align`, :func:`polar`, :func:`svd` and :func:`eigh` take tensors on any
device, batched and broadcasting as the NumPy API (point sets ``(..., n, d)``, d = 2 or 3,
weights ``(..., n)``), and return tensors that carry exact first derivatives with respect to
every floating input (``derivations/gradients.md``):

- the RMSD's gradient is the envelope theorem's, ``(2/W) wᵢ ρᵢ`` with the residuals ρ, and
  needs no derivative of the rotation: exact and finite everywhere (0 where the RMSD is 0);
- the rotation's comes from the signed singular values σ̃ of the cross-covariance, through
  ``1/(σ̃ᵢ + σ̃ⱼ)``; it exists wherever the rotation is unique, repeated singular values
  included, and grows like the condition number ``κ = σ₁/(σ_{d−1} + σ̃_d)``. Where
  ``σ_{d−1} + σ̃_d ≤ 4 d ε σ₁``, :class:`Alignment`'s ``degenerate`` is set and the terms of
  the pairs below that cut are 0 (the rotation taken not to move where the data do not fix
  it): gradients stay finite, never NaN or Inf;
- :func:`svd`'s and :func:`eigh`'s are exact where the factors are unique; inside a repeated
  block the factors are taken not to turn, exact for every loss such turns do not change.

float32 and float64 as the NumPy API (mixed inputs promote to float64); float16 and bfloat16
are computed in float32 and returned in their dtype. Second derivatives are not provided:
``backward(create_graph=True)`` through these functions raises. The operators are
registered with ``torch.library`` (``shapematch::align``, ``shapematch::rmsd``,
``shapematch::polar``, ``shapematch::svd``, ``shapematch::eigh``), so
``torch.compile(fullgraph=True)`` traces them and ``torch.func.vmap`` maps over them
(``torch.func.grad`` does not: use ``backward`` or ``torch.autograd.grad``). CPU tensors run
the Rust core on the tensors' memory; CUDA tensors run the same algorithms as batched torch
operations. Needs the extra ``shapematch[torch]`` (torch >= 2.4).

Examples
--------
>>> import torch, shapematch.torch as smt
>>> ref = torch.tensor([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 2.0, 0.0], [0.0, 0.0, 3.0]])
>>> x = (ref + 0.1 * torch.arange(12.0).reshape(4, 3).sin()).requires_grad_()
>>> loss = smt.rmsd(x, ref)
>>> loss.backward()
>>> x.grad.shape
torch.Size([4, 3])
"""

from __future__ import annotations

from typing import NamedTuple

import torch
from torch import Tensor

from shapematch.torch import _checks, _ops

__all__ = [
    "Alignment",
    "EighResult",
    "PolarResult",
    "SVDResult",
    "align",
    "eigh",
    "polar",
    "rmsd",
    "svd",
]


class Alignment(NamedTuple):
    """The similarity transform ``x ↦ scale · rotation · x + translation`` found by
    :func:`align`, as tensors with the batch shape ``...`` in front.

    Attributes
    ----------
    rotation : (..., d, d)
    translation : (..., d)
    scale : (...)
        1 for rigid alignment.
    rmsd : (...)
    rank : (...) int64
        As :class:`shapematch.Alignment`'s (not differentiable).
    degenerate : (...) bool
        ``σ_{d−1} + σ̃_d ≤ 4 d ε σ₁`` (with ``reflection=True``, ``σ_d ≤ 4 d ε σ₁``): the fit
        is not determined by the points to working precision, and the rotation's gradient
        drops the undetermined directions.

    Examples
    --------
    >>> import torch, shapematch.torch as smt
    >>> line = torch.tensor([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [2.0, 0.0, 0.0]])
    >>> fit = smt.align(line, line + 1.0)
    >>> bool(fit.degenerate), int(fit.rank)
    (True, 1)
    >>> fit.apply(line)[0]
    tensor([1., 1., 1.])
    """

    rotation: Tensor
    translation: Tensor
    scale: Tensor
    rmsd: Tensor
    rank: Tensor
    degenerate: Tensor

    def apply(self, points: Tensor) -> Tensor:
        """``scale · rotation · p + translation`` for points ``(..., n, d)``."""
        m = self.rotation * self.scale[..., None, None]
        return points @ m.mT + self.translation[..., None, :]


class PolarResult(NamedTuple):
    """``A = rotation @ stretch`` from :func:`polar`.

    Attributes
    ----------
    rotation : (..., n, n)
        A proper rotation.
    stretch : (..., n, n)
        Symmetric.

    Examples
    --------
    >>> import torch, shapematch.torch as smt
    >>> smt.polar(torch.tensor([[2.0, 0.0], [0.0, 3.0]])).stretch
    tensor([[2., 0.],
            [0., 3.]])
    """

    rotation: Tensor
    stretch: Tensor


class SVDResult(NamedTuple):
    """``A = U @ (S[..., None] * Vh)`` from :func:`svd`.

    Attributes
    ----------
    U : (..., n, n)
        The left singular vectors as columns.
    S : (..., n)
        Descending (with ``rotations=True``, ``|S|`` descending and only the last possibly
        negative).
    Vh : (..., n, n)
        The right singular vectors as rows.

    Examples
    --------
    >>> import torch, shapematch.torch as smt
    >>> smt.svd(torch.tensor([[3.0, 0.0], [0.0, -4.0]])).S
    tensor([4., 3.])
    """

    U: Tensor
    S: Tensor
    Vh: Tensor


class EighResult(NamedTuple):
    """``A @ eigenvectors = eigenvectors * eigenvalues[..., None, :]`` from :func:`eigh`.

    Attributes
    ----------
    eigenvalues : (..., n)
        Ascending.
    eigenvectors : (..., n, n)
        Orthonormal columns, column ``i`` belonging to ``eigenvalues[..., i]``.

    Examples
    --------
    >>> import torch, shapematch.torch as smt
    >>> smt.eigh(torch.tensor([[2.0, 1.0], [1.0, 2.0]])).eigenvalues
    tensor([1., 3.])
    """

    eigenvalues: Tensor
    eigenvectors: Tensor


def _prepare(
    source: object, target: object, weights: object
) -> tuple[Tensor, Tensor, Tensor | None, torch.dtype]:
    x = _checks.real_tensor(source, "source")
    y = _checks.real_tensor(target, "target")
    w = None if weights is None else _checks.real_tensor(weights, "weights")
    _checks.same_device(source=x, target=y, weights=w)
    _checks.point_pairs(x, y, w)
    dtype = x.dtype
    if dtype in _checks.COMPUTED and y.dtype == dtype and (w is None or w.dtype == dtype):
        return x, y, w, dtype  # the common case, without the conversions' calls
    dtype = _checks.compute_dtype(x, y, w)
    out = _checks.result_dtype(x, y, w)
    x, y = x.to(dtype), y.to(dtype)
    w = None if w is None else w.to(dtype)
    return x, y, w, out


def rmsd(
    source: object,
    target: object,
    *,
    weights: object = None,
    scale: bool = False,
    reflection: bool = False,
) -> Tensor:
    """The RMSD after the best rigid (or similarity) alignment of ``source`` onto
    ``target``, differentiable in both point sets and the weights.

    Parameters
    ----------
    source, target : Tensor, shape (..., n, d), d in {2, 3}
        Point sets; the batch shapes broadcast.
    weights : Tensor, shape (..., n), optional
        Non-negative, not all zero per item.
    scale : bool
        Also fit a uniform scale (the RMSD is then in the target's units).
    reflection : bool
        Allow an improper orthogonal transform.

    Returns
    -------
    Tensor, shape (...)
        In the inputs' dtype (float16 and bfloat16 inputs: computed in float32).

    Notes
    -----
    The gradient is the envelope theorem's, ``∂e/∂yᵢ = wᵢ ρᵢ / (W e)`` with ρ the residuals
    after the fit (and ``∂e/∂xᵢ = −c wᵢ Rᵀρᵢ / (W e)``), finite everywhere and 0 where
    the RMSD is 0; it needs no derivative of the rotation.

    Examples
    --------
    >>> import torch, shapematch.torch as smt
    >>> square = torch.tensor([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
    >>> float(smt.rmsd(square + 5.0, square))
    0.0
    """
    x, y, w, out = _prepare(source, target, weights)
    e = _ops.rmsd_op(x, y, w, bool(scale), bool(reflection))[0]
    return e if e.dtype == out else e.to(out)


def align(
    source: object,
    target: object,
    *,
    weights: object = None,
    scale: bool = False,
    reflection: bool = False,
) -> Alignment:
    """The transform ``T(x) = scale · rotation · x + translation`` minimising
    ``Σ wᵢ ‖targetᵢ − T(sourceᵢ)‖²``, differentiable.

    Parameters
    ----------
    source, target : Tensor, shape (..., n, d), d in {2, 3}
        Point sets; the batch shapes broadcast.
    weights : Tensor, shape (..., n), optional
        Non-negative, not all zero per item.
    scale : bool
        Also fit a uniform scale.
    reflection : bool
        Allow an improper orthogonal transform.

    Returns
    -------
    Alignment
        Every floating field carries gradients to both point sets and the weights; ``rank``
        and ``degenerate`` do not.

    Examples
    --------
    >>> import torch, shapematch.torch as smt
    >>> square = torch.tensor([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
    >>> fit = smt.align(square, square + torch.tensor([2.0, 3.0]))
    >>> fit.translation
    tensor([2., 3.])
    >>> bool(fit.degenerate)
    False
    """
    x, y, w, out = _prepare(source, target, weights)
    r, t, c, e, k, dg = _ops.align_op(x, y, w, bool(scale), bool(reflection))
    return Alignment(r.to(out), t.to(out), c.to(out), e.to(out), k, dg)


def polar(a: object) -> PolarResult:
    """Right polar decomposition ``A = R S``, differentiable, ``R`` a proper rotation.

    Parameters
    ----------
    a : Tensor, shape (..., n, n), n in {2, 3}
        The matrices; one with a NaN or Inf gives NaN factors, as :func:`shapematch.polar`.

    Returns
    -------
    PolarResult
        ``rotation`` and ``stretch``. Their gradient is ``derivations/gradients.md``'s
        section 5; where the smallest pair of signed singular values sums to at most
        ``4 n ε σ₁``, that pair's terms are 0.

    Examples
    --------
    >>> import torch, shapematch.torch as smt
    >>> r, s = smt.polar(torch.tensor([[0.0, -2.0], [2.0, 0.0]]))
    >>> r
    tensor([[ 0., -1.],
            [ 1.,  0.]])
    """
    t, out = _matrices(a)
    r, s = _ops.polar_op(t)
    return PolarResult(r.to(out), s.to(out))


def _matrices(a: object) -> tuple[Tensor, torch.dtype]:
    t = _checks.real_tensor(a, "a")
    _checks.square_stack(t)
    return t.to(_checks.compute_dtype(t)), _checks.result_dtype(t)


def svd(a: object, *, rotations: bool = False) -> SVDResult:
    """Singular value decomposition ``A = U diag(S) Vh`` of 2×2 or 3×3 matrices,
    differentiable, as :func:`shapematch.svd`.

    Parameters
    ----------
    a : Tensor, shape (..., n, n), n in {2, 3}
        The matrices; one with a NaN or Inf gives NaN factors.
    rotations : bool
        ``det U = det Vh = +1`` with the sign of ``det A`` on the last singular value.

    Returns
    -------
    SVDResult
        ``U``, ``S``, ``Vh``, differentiable (``derivations/gradients.md``, section 6).

    Notes
    -----
    Where two singular values are within ``4 n ε σ₁`` of each other (or, for the pair sums,
    of minus each other), U and V are not unique, and the gradient's term for that pair is
    taken as 0: U and V do not rotate inside the repeated block. That is the exact gradient
    of every loss that is unchanged by such rotations near the input (functions of ``S``, of
    ``U @ Vh``, of the singular subspaces of separated values); no rule on ``U``, ``S`` and
    ``Vh``'s gradients can be exact for every loss there (section 6 shows why), so
    ``U @ diag(S) @ Vh`` itself, whose gradient is 1, is not among them: use the input, or
    :func:`polar`, whose factors are exact at repeated singular values.

    Examples
    --------
    >>> import torch, shapematch.torch as smt
    >>> a = torch.tensor([[2.0, 1.0], [0.0, 1.0]], requires_grad=True)
    >>> smt.svd(a).S.sum().backward()  # the nuclear norm's gradient, U Vh
    >>> torch.allclose(a.grad @ a.grad.T, torch.eye(2))
    True
    """
    t, out = _matrices(a)
    u, s, vh = _ops.svd_op(t, bool(rotations))
    return SVDResult(u.to(out), s.to(out), vh.to(out))


def eigh(a: object) -> EighResult:
    """Eigendecomposition of symmetric 2×2 or 3×3 matrices from their lower triangle,
    differentiable, as :func:`shapematch.eigh`.

    Parameters
    ----------
    a : Tensor, shape (..., n, n), n in {2, 3}
        Only the lower triangle is read (and gets a gradient); NaN or Inf there gives NaN
        outputs for that matrix.

    Returns
    -------
    EighResult
        ``eigenvalues`` ascending and ``eigenvectors``, differentiable
        (``derivations/gradients.md``, section 7).

    Notes
    -----
    The gradient is the derivative in the lower triangle's entries: an entry below the
    diagonal stands for both of its places, so its gradient is twice the symmetric
    gradient's, and the entries above get 0. Where two eigenvalues are within
    ``4 n ε max|λ|`` of each other, their term is taken as 0, as for :func:`svd`.

    Examples
    --------
    >>> import torch, shapematch.torch as smt
    >>> a = torch.tensor([[2.0, 0.0], [1.0, 2.0]], requires_grad=True)
    >>> smt.eigh(a).eigenvalues[1].backward()
    >>> a.grad
    tensor([[0.5000, 0.0000],
            [1.0000, 0.5000]])
    """
    t, out = _matrices(a)
    w, v = _ops.eigh_op(t)
    return EighResult(w.to(out), v.to(out))
