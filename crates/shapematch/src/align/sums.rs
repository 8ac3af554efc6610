//! The sums over points behind alignment — centroids, cross-covariance, source variance and
//! residuals — in f64 whatever the input precision.
//!
//! Points are taken four at a time as one block of `4·D` coordinates, exactly as they lie in
//! memory (`x₀ y₀ z₀ x₁ y₁ …`), and every sum is kept per position in the block. A product of
//! two different coordinates of a point uses the block with each point's coordinates rotated
//! (`rot(j, r)`: coordinate `a` of point `p` is paired with coordinate `(a + r) mod D` of the
//! same point), so all arithmetic is on whole blocks with fixed permutations: it vectorises
//! without gathering x, y and z apart, and the per-position partial sums break the chain of
//! dependent additions. The partial sums are added up in a fixed order at the end, so results
//! do not depend on the caller (one pair or a batch, any thread).

use super::weight;
use crate::lane::Real;
use crate::mat::{Mat, Vector};

/// Points per block.
const P: usize = 4;
/// Room for the largest block (4 points of 3 coordinates); 2-D blocks use the first 8.
const LEN: usize = 12;

type Block = [f64; LEN];

/// Position in the block of coordinate `(a + r) mod D` of the point at position `j`.
#[inline(always)]
const fn rot<const D: usize>(j: usize, r: usize) -> usize {
    (j / D) * D + (j % D + r) % D
}

/// `v[j % D]` at every position `j`.
#[inline(always)]
fn spread<const D: usize>(v: Vector<f64, D>) -> Block {
    let mut b = [0.0; LEN];
    for j in 0..P * D {
        b[j] = v.0[j % D];
    }
    b
}

/// `Σ_j b[j]` over the positions holding coordinate `a`, in order.
#[inline(always)]
fn gather<const D: usize>(b: &Block, a: usize) -> f64 {
    let mut s = b[a];
    for p in 1..P {
        s += b[p * D + a];
    }
    s
}

/// Runs `$body` with `$s`, `$t` (the block's coordinates, as `&[T]` of length `4·D`) and `$w`
/// (each point's weight at each of its positions) bound to each block in turn. Points past the
/// end of a partial last block have coordinates 0 and weight 0, so every sum must carry a
/// factor `w`. The body reads the input where it lies: copying a block into a local array
/// first would make each wide load wait on several narrow stores. A macro rather than a
/// function taking a closure, so the body is always compiled inline.
macro_rules! for_blocks {
    ($d:expr, $src:expr, $tgt:expr, $wts:expr, |$s:ident, $t:ident, $w:ident| $body:block) => {{
        let (src, tgt, wts) = ($src, $tgt, $wts);
        let n = src.len() / $d;
        let full = n / P;
        let (src, tgt) = (&src[..n * $d], &tgt[..n * $d]);
        for b in 0..full {
            let ($s, $t) = (&src[b * P * $d..][..P * $d], &tgt[b * P * $d..][..P * $d]);
            let mut $w = [1.0; LEN];
            if let Some(wv) = wts {
                let wv = &wv[b * P..][..P];
                for j in 0..P * $d {
                    $w[j] = wv[j / $d].to_f64();
                }
            }
            $body
        }
        if full * P < n {
            let first = full * P;
            let (mut ps, mut pt, mut $w) = (
                [Default::default(); LEN],
                [Default::default(); LEN],
                [0.0; LEN],
            );
            for j in 0..(n - first) * $d {
                ps[j] = src[first * $d + j];
                pt[j] = tgt[first * $d + j];
                $w[j] = weight(wts, first + j / $d);
            }
            let ($s, $t) = (&ps[..P * $d], &pt[..P * $d]);
            $body
        }
    }};
}

/// Weighted centroids of source and target, and the total weight.
#[inline(always)]
pub(super) fn centroids<T: Real, const D: usize>(
    s: &[T],
    t: &[T],
    w: Option<&[T]>,
) -> (Vector<f64, D>, Vector<f64, D>, f64) {
    let (mut ss, mut st, mut sw) = ([0.0; LEN], [0.0; LEN], [0.0; LEN]);
    for_blocks!(D, s, t, w, |bs, bt, bw| {
        for j in 0..P * D {
            ss[j] += bs[j].to_f64() * bw[j];
            st[j] += bt[j].to_f64() * bw[j];
            sw[j] += bw[j];
        }
    });
    // Each point's weight sits at all D of its positions; count it at coordinate 0 only.
    let total = gather::<D>(&sw, 0);
    let cs = Vector(core::array::from_fn(|a| gather::<D>(&ss, a)));
    let ct = Vector(core::array::from_fn(|a| gather::<D>(&st, a)));
    (cs / total, ct / total, total)
}

/// `H = Σ wᵢ (sᵢ − s̄)(tᵢ − t̄)ᵀ`.
#[inline(always)]
pub(super) fn covariance<T: Real, const D: usize>(
    s: &[T],
    t: &[T],
    w: Option<&[T]>,
    cs: Vector<f64, D>,
    ct: Vector<f64, D>,
) -> Mat<f64, D> {
    let (cs, ct) = (spread(cs), spread(ct));
    // acc[r][j]: Σ ds_a dt_(a+r) for the coordinate a at position j.
    let mut acc = [[0.0; LEN]; 3];
    for_blocks!(D, s, t, w, |bs, bt, bw| {
        let (mut ds, mut dt) = ([0.0; LEN], [0.0; LEN]);
        for j in 0..P * D {
            ds[j] = (bs[j].to_f64() - cs[j]) * bw[j];
            dt[j] = bt[j].to_f64() - ct[j];
        }
        for r in 0..D {
            for j in 0..P * D {
                acc[r][j] += ds[j] * dt[rot::<D>(j, r)];
            }
        }
    });
    let mut h = Mat::zero();
    for a in 0..D {
        for r in 0..D {
            h.0[a][(a + r) % D] = gather::<D>(&acc[r], a);
        }
    }
    h
}

/// `Σ wᵢ ‖sᵢ − s̄‖²`.
#[inline(always)]
pub(super) fn source_variance<T: Real, const D: usize>(
    s: &[T],
    w: Option<&[T]>,
    cs: Vector<f64, D>,
) -> f64 {
    let cs = spread(cs);
    let mut acc = [0.0; LEN];
    for_blocks!(D, s, s, w, |bs, _bt, bw| {
        for j in 0..P * D {
            let d = bs[j].to_f64() - cs[j];
            acc[j] += d * d * bw[j];
        }
    });
    (0..D).map(|a| gather::<D>(&acc, a)).sum()
}

/// `Σ wᵢ ‖tᵢ − (M sᵢ + b)‖²`.
#[inline(always)]
pub(crate) fn residual<T: Real, const D: usize>(
    s: &[T],
    t: &[T],
    w: Option<&[T]>,
    m: &Mat<f64, D>,
    b: Vector<f64, D>,
) -> f64 {
    let b = spread(b);
    // mr[r][j] = M[a][(a + r) mod D] for the coordinate a at position j.
    let mut mr = [[0.0; LEN]; 3];
    for r in 0..D {
        for j in 0..P * D {
            let a = j % D;
            mr[r][j] = m.0[a][(a + r) % D];
        }
    }
    let mut acc = [0.0; LEN];
    for_blocks!(D, s, t, w, |bs, bt, bw| {
        let mut e = [0.0; LEN];
        for j in 0..P * D {
            e[j] = bt[j].to_f64() - b[j];
        }
        for r in 0..D {
            for j in 0..P * D {
                e[j] -= mr[r][j] * bs[rot::<D>(j, r)].to_f64();
            }
        }
        for j in 0..P * D {
            acc[j] += e[j] * e[j] * bw[j];
        }
    });
    (0..D).map(|a| gather::<D>(&acc, a)).sum()
}

/// `(Σ wᵢ ‖tᵢ − sᵢ‖², Σ wᵢ)`.
#[inline(always)]
pub(super) fn plain_residual<T: Real, const D: usize>(
    s: &[T],
    t: &[T],
    w: Option<&[T]>,
) -> (f64, f64) {
    let (mut acc, mut sw) = ([0.0; LEN], [0.0; LEN]);
    for_blocks!(D, s, t, w, |bs, bt, bw| {
        for j in 0..P * D {
            let e = bt[j].to_f64() - bs[j].to_f64();
            acc[j] += e * e * bw[j];
            sw[j] += bw[j];
        }
    });
    (
        (0..D).map(|a| gather::<D>(&acc, a)).sum(),
        gather::<D>(&sw, 0),
    )
}
