//! # shapematch
//!
//! Small-matrix linear algebra for 2 and 3 dimensions, written for accuracy first: the seed's
//! 2x2 algebra ([`Mat`], [`Vector`]), the SVD in two conventions, the symmetric
//! eigendecomposition and the polar decomposition ([`Decompose`]), for one matrix or for
//! batches of millions ([`decomp::batch`]); point-set alignment with known correspondences
//! ([`mod@align`]) and without them ([`mod@icp`]).
//!
//! ```
//! use shapematch::{Decompose, DMat3};
//! let a = DMat3::from_rows([[2.0, 0.0, 0.0], [0.0, -3.0, 0.0], [0.0, 0.0, 1.0]]);
//! let svd = a.svd();
//! assert_eq!(svd.s.0, [3.0, 2.0, 1.0]);
//! let rec = svd.u * DMat3::from_diagonal(svd.s) * svd.v.transpose();
//! assert!((rec - a).frobenius_norm() < 1e-14);
//! ```
//!
//! Everything numerical is generic over [`lane::Lane`], so the scalar functions here are the
//! reference that any lane-parallel instantiation must reproduce.

pub mod align;
pub mod alloc;
pub mod decomp;
mod error;
pub mod grad;
pub mod icp;
pub mod lane;
pub mod mat;
pub mod pairwise;
pub mod sim;
pub mod simd;
pub mod threads;
mod transpose;
pub mod voxels;

pub use align::{align, align_affine, AffineAlignment, AlignOptions, Alignment, Points};
pub use decomp::{Decompose, Eigh, Polar, Svd};
pub use error::Error;
pub use icp::{icp, IcpOptions, Pose, Registration, Starts, Target};
pub use lane::{Lane, Mask, Real};
pub use mat::{DMat2, DMat3, DVec2, DVec3, Mat, Mat2, Mat3, Vec2, Vec3, Vector};
pub use voxels::{voxel_centroids, VoxelCentroids};
