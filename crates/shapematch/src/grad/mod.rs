//! Derivatives of the alignment's outputs, for automatic differentiation
//! (derivations/gradients.md): the RMSD's gradient in both point sets and the weights, from
//! each item's fit alone; the polar decomposition's, over the signed singular values; each
//! item's centroids and cross-covariance, from which the alignment's derivative starts; the
//! SVD's and the symmetric eigendecomposition's, from their factors.

mod factors;
mod moments;
mod polar;
mod rmsd;

use crate::lane::Real;
use crate::mat::Mat;

pub use factors::{eigh_gradient, svd_gradient, FactorGradients};
pub use moments::{moments_len, pair_moments};
pub use polar::polar_gradient;
pub use rmsd::{align_terms_len, rmsd_gradient, Gradients, RmsdFits};

/// One row-major `N×N` matrix of `a`, widened to f64: the backward kernels compute each
/// matrix in f64 and round once.
fn to_mat<T: Real, const N: usize>(a: &[T]) -> Mat<f64, N> {
    Mat(core::array::from_fn(|i| {
        core::array::from_fn(|j| a[i * N + j].to_f64())
    }))
}
