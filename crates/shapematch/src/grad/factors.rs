//! The SVD's and the symmetric eigendecomposition's vector–Jacobian products
//! (derivations/gradients.md, sections 6 and 7), from the forward's factors:
//! Ā = U (diag σ̄ + ½ E ∘ (X − Xᵀ) + ½ G ∘ (Y − Yᵀ)) Vᵀ with X = UᵀŪ + VᵀV̄, Y = UᵀŪ − VᵀV̄,
//! Eᵢⱼ = 1/(σⱼ − σᵢ), Gᵢⱼ = 1/(σⱼ + σᵢ); and Ā = V (diag λ̄ + F ∘ (M − Mᵀ)/2) Vᵀ with
//! M = VᵀV̄, Fᵢⱼ = 1/(λⱼ − λᵢ), returned on the lower triangle `eigh` reads. Every inverse is 0
//! inside the band |denominator| ≤ 4 N ε max|σ| (ε of the input's precision). Each matrix in
//! f64, rounded once.

use crate::lane::Real;
use crate::mat::Mat;
use crate::threads::run_chunked;
use crate::Error;

use super::to_mat;

fn check<T>(name: &str, g: Option<&[T]>, len: usize) -> Result<(), Error> {
    match g {
        Some(g) if g.len() != len => Err(Error::BufferLength {
            buffer: name.into(),
            expected: len,
            got: g.len(),
        }),
        _ => Ok(()),
    }
}

/// `num(i, j)/(vⱼ + sign·vᵢ)`, 0 on the diagonal and inside the band. Divided, not
/// multiplied by the inverse, which overflows for subnormal matrices and meets a 0.
fn over_gaps<const N: usize>(
    v: &[f64; N],
    sign: f64,
    cut: f64,
    num: impl Fn(usize, usize) -> f64,
) -> [[f64; N]; N] {
    let top = v.iter().fold(0.0f64, |m, x| m.max(x.abs()));
    core::array::from_fn(|i| {
        core::array::from_fn(|j| {
            let gap = v[j] + sign * v[i];
            if i == j || gap.abs() <= cut * top {
                0.0
            } else {
                num(i, j) / gap
            }
        })
    })
}

/// The loss's derivatives in the factors of [`svd_gradient`] (each as long as its factor, or
/// `None` for zero).
pub struct FactorGradients<'a, T> {
    /// ∂L/∂U (`B·N·N`), or ∂L/∂eigenvectors.
    pub vectors: Option<&'a [T]>,
    /// ∂L/∂S (`B·N`), or ∂L/∂eigenvalues.
    pub values: Option<&'a [T]>,
    /// ∂L/∂Vh (`B·N·N`); unused by [`eigh_gradient`].
    pub right: Option<&'a [T]>,
}

/// Ā of `A = U diag(s) Vh` for every matrix, from the forward's `u`, `s`, `vh` (signed `s`
/// allowed: `rotations=True`), into `out` (`B·N·N`). NaN factors give NaN.
///
/// # Errors
/// [`Error::PartialItem`] or [`Error::BufferLength`] when the buffers do not hold whole,
/// matching items.
pub fn svd_gradient<T: Real, const N: usize>(
    (u, s, vh): (&[T], &[T], &[T]),
    grads: FactorGradients<'_, T>,
    out: &mut [T],
) -> Result<(), Error> {
    let nn = N * N;
    let items = u.len() / nn;
    check("singular values", Some(s), items * N)?;
    check("Vh", Some(vh), u.len())?;
    check("U gradient", grads.vectors, u.len())?;
    check("S gradient", grads.values, items * N)?;
    check("Vh gradient", grads.right, u.len())?;
    let cut = 4.0 * N as f64 * T::epsilon().to_f64();
    run_chunked(u, nn, [("gradient", out, nn)], |first, u, [o]| {
        for i in 0..u.len() / nn {
            let (at, item) = ((first + i) * nn, first + i);
            let um = to_mat::<T, N>(&u[i * nn..][..nn]);
            let vm = to_mat::<T, N>(&vh[at..at + nn]);
            let sv: [f64; N] = core::array::from_fn(|k| s[item * N + k].to_f64());
            let mut p = Mat::<f64, N>::zero();
            if let Some(g) = grads.values {
                for k in 0..N {
                    p.0[k][k] = g[item * N + k].to_f64();
                }
            }
            if grads.vectors.is_some() || grads.right.is_some() {
                let load = |g: Option<&[T]>| g.map(|g| to_mat::<T, N>(&g[at..at + nn]));
                let j = load(grads.vectors).map_or(Mat::zero(), |g| um.transpose() * g);
                let k = load(grads.right).map_or(Mat::zero(), |g| vm * g.transpose());
                let (x, y) = (j + k, j - k);
                let e = over_gaps(&sv, -1.0, cut, |a, b| x.0[a][b] - x.0[b][a]);
                let f = over_gaps(&sv, 1.0, cut, |a, b| y.0[a][b] - y.0[b][a]);
                for a in 0..N {
                    for b in 0..N {
                        p.0[a][b] += 0.5 * (e[a][b] + f[a][b]);
                    }
                }
            }
            let g = um * p * vm;
            for (k, slot) in o[i * nn..(i + 1) * nn].iter_mut().enumerate() {
                *slot = T::splat(g.0[k / N][k % N]);
            }
        }
    })
}

/// Ā of the symmetric eigendecomposition for every matrix, from the forward's eigenvalues
/// `w` (`B·N`) and eigenvectors `v` (`B·N·N`, columns), into `out` (`B·N·N`) on the lower
/// triangle (an entry below the diagonal stands for both places; the upper triangle 0).
///
/// # Errors
/// As [`svd_gradient`].
pub fn eigh_gradient<T: Real, const N: usize>(
    (w, v): (&[T], &[T]),
    grads: FactorGradients<'_, T>,
    out: &mut [T],
) -> Result<(), Error> {
    let nn = N * N;
    let items = v.len() / nn;
    check("eigenvalues", Some(w), items * N)?;
    check("eigenvector gradient", grads.vectors, v.len())?;
    check("eigenvalue gradient", grads.values, items * N)?;
    let cut = 4.0 * N as f64 * T::epsilon().to_f64();
    run_chunked(v, nn, [("gradient", out, nn)], |first, v, [o]| {
        for i in 0..v.len() / nn {
            let (at, item) = ((first + i) * nn, first + i);
            let vm = to_mat::<T, N>(&v[i * nn..][..nn]);
            let lam: [f64; N] = core::array::from_fn(|k| w[item * N + k].to_f64());
            let mut m = Mat::<f64, N>::zero();
            if let Some(g) = grads.values {
                for k in 0..N {
                    m.0[k][k] = g[item * N + k].to_f64();
                }
            }
            if let Some(g) = grads.vectors {
                let x = vm.transpose() * to_mat::<T, N>(&g[at..at + nn]);
                let f = over_gaps(&lam, -1.0, cut, |a, b| x.0[a][b] - x.0[b][a]);
                for a in 0..N {
                    for b in 0..N {
                        m.0[a][b] += f[a][b] * 0.5;
                    }
                }
            }
            let sym = vm * m * vm.transpose();
            for (k, slot) in o[i * nn..(i + 1) * nn].iter_mut().enumerate() {
                let (a, b) = (k / N, k % N);
                let value = match a.cmp(&b) {
                    core::cmp::Ordering::Greater => sym.0[a][b] + sym.0[b][a],
                    core::cmp::Ordering::Equal => sym.0[a][a],
                    core::cmp::Ordering::Less => 0.0,
                };
                *slot = T::splat(value);
            }
        }
    })
}
