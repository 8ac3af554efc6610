//! The polar decomposition's vector–Jacobian product (derivations/gradients.md, sections 2
//! and 5): from A = U diag(σ̃) Vᵀ with proper U, V (the signed SVD), R = U Vᵀ and
//! S = V diag(σ̃) Vᵀ, so
//! Ā = R S̄ₛ + 2 R V (F ∘ skew(Vᵀ Rᵀ (R̄ + A S̄ₛ) V)) Vᵀ, Fᵢⱼ = 1/(σ̃ᵢ + σ̃ⱼ),
//! S̄ₛ the symmetric part of S̄, and F = 0 for the pairs with σ̃ᵢ + σ̃ⱼ ≤ 4 N ε σ₁ (the
//! degenerate rule, ε of the input's precision). Each matrix in f64, rounded once.

use crate::alloc::filled;
use crate::decomp::{batch, Decompose, Svd};
use crate::lane::Real;
use crate::mat::Mat;
use crate::threads::run_chunked;
use crate::Error;

use super::to_mat;

/// `Ā` for every matrix of `a` (`B·N·N`, row-major) from the loss's derivatives in the
/// rotation and the stretch (each `B·N·N`, or `None` for zero), into `out` (`B·N·N`); NaN
/// where the matrix has a NaN or Inf, as its factors.
///
/// # Errors
/// [`Error::PartialItem`] or [`Error::BufferLength`] when the buffers do not hold whole,
/// matching items.
pub fn polar_gradient<T: Real, const N: usize>(
    a: &[T],
    grad_rotation: Option<&[T]>,
    grad_stretch: Option<&[T]>,
    out: &mut [T],
) -> Result<(), Error>
where
    Mat<<f64 as Real>::Wide, N>: Decompose<<f64 as Real>::Wide, N>,
    Mat<<f64 as Real>::Wide512, N>: Decompose<<f64 as Real>::Wide512, N>,
{
    let nn = N * N;
    for (name, g) in [
        ("rotation gradient", grad_rotation),
        ("stretch gradient", grad_stretch),
    ] {
        if let Some(g) = g {
            if g.len() != a.len() {
                return Err(Error::BufferLength {
                    buffer: name.into(),
                    expected: a.len(),
                    got: g.len(),
                });
            }
        }
    }
    // Section 5's cut, 4 n ε σ₁: above the computed singular values' own rounding.
    let cut = 4.0 * N as f64 * T::epsilon().to_f64();
    let failed = core::sync::atomic::AtomicBool::new(false);
    run_chunked(a, nn, [("gradient", out, nn)], |first, a, [o]| {
        let Ok((a64, u, s, vt)) = chunk_svd::<T, N>(a) else {
            failed.store(true, core::sync::atomic::Ordering::Relaxed);
            return;
        };
        for i in 0..a.len() / nn {
            let at = (first + i) * nn;
            let load = |g: Option<&[T]>| g.map(|g| to_mat::<T, N>(&g[at..at + nn]));
            let svd = Svd {
                u: to_mat::<f64, N>(&u[i * nn..][..nn]),
                s: crate::mat::Vector(core::array::from_fn(|k| s[i * N + k])),
                v: to_mat::<f64, N>(&vt[i * nn..][..nn]).transpose(),
            };
            let g = vjp::<N>(
                &to_mat::<f64, N>(&a64[i * nn..][..nn]),
                &svd,
                load(grad_rotation),
                load(grad_stretch),
                cut,
            );
            for (k, slot) in o[i * nn..(i + 1) * nn].iter_mut().enumerate() {
                *slot = T::splat(g.0[k / N][k % N]);
            }
        }
    })?;
    if failed.into_inner() {
        return Err(Error::OutOfMemory {
            bytes: 3 * a.len() * core::mem::size_of::<f64>(),
        });
    }
    Ok(())
}

type ChunkSvd = (Vec<f64>, Vec<f64>, Vec<f64>, Vec<f64>);

/// A chunk's matrices in f64 and their signed SVDs (`U`, `s`, `Vᵀ`) by the batch's lanes,
/// bit for bit the scalar `svd_rotations`.
fn chunk_svd<T: Real, const N: usize>(a: &[T]) -> Result<ChunkSvd, Error>
where
    Mat<<f64 as Real>::Wide, N>: Decompose<<f64 as Real>::Wide, N>,
    Mat<<f64 as Real>::Wide512, N>: Decompose<<f64 as Real>::Wide512, N>,
{
    let mut a64 = filled(0.0, a.len())?;
    a64.iter_mut().zip(a).for_each(|(o, x)| *o = x.to_f64());
    let (mut u, mut vt) = (filled(0.0, a.len())?, filled(0.0, a.len())?);
    let mut s = filled(0.0, a.len() / N)?;
    batch::svd::<f64, N>(&a64, true, &mut u, &mut s, &mut vt)?;
    Ok((a64, u, s, vt))
}

/// One matrix's Ā from its signed SVD (`Decompose::svd_rotations`: proper U and V).
fn vjp<const N: usize>(
    a: &Mat<f64, N>,
    svd: &Svd<f64, N>,
    g_r: Option<Mat<f64, N>>,
    g_s: Option<Mat<f64, N>>,
    cut: f64,
) -> Mat<f64, N> {
    if !a.0.iter().flatten().all(|x| x.is_finite()) {
        return Mat([[f64::NAN; N]; N]);
    }
    let (u, v) = (svd.u, svd.v);
    let r = u * v.transpose();
    let mut g = g_r.unwrap_or_else(Mat::zero);
    let mut out = Mat::zero();
    if let Some(s) = g_s {
        let sym = (s + s.transpose()) * 0.5;
        g = g + *a * sym;
        out = r * sym;
    }
    let s1 = svd.s.0[0].abs();
    let inner = v.transpose() * r.transpose() * g * v;
    let y = Mat(core::array::from_fn(|i| {
        core::array::from_fn(|j| {
            let pair = svd.s.0[i] + svd.s.0[j];
            if i == j || pair <= cut * s1 {
                0.0
            } else {
                (inner.0[i][j] - inner.0[j][i]) / (2.0 * pair)
            }
        })
    }));
    out + r * v * y * v.transpose() * 2.0
}
