//! The sums of one pair of point sets: centroids, cross-covariance, source variance and
//! residual.

use super::{prefetch_following, sum, sums, BlockMath, Pass, Weights, P};
use crate::lane::Real;
use crate::mat::{Mat, Vector};
use core::marker::PhantomData;

/// A point set's weighted centroid `c`, as the float nearest to it (`hi`) and the exact rest
/// (`lo = c − hi`, at most half an ulp of `hi`). `c` itself is found relative to the set's
/// first point (the mean of `xᵢ − x₀`, exact differences for nearby points), so it carries
/// the accuracy of the spread however far the set lies from the origin.
///
/// The later passes centre by one subtraction, `xᵢ − hi`, which is exact far from the origin
/// (within a factor 2 of `hi`) and accurate to ε of the centred value near it; that makes
/// every centred value `xᵢ − c + lo`, a known constant too much, whose effect on each sum is
/// removed in closed form: `−W·lo_s lo_tᵀ` on `H`, `−W‖e‖²` on the residual (`e` the bias of
/// the residuals). Where that closed form would cancel (a near-perfect fit far from the
/// origin, whose residuals are below the bias), the pass is repeated with the centred values
/// taken exactly as `(xᵢ − hi) − lo`.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Centre<const D: usize> {
    pub(crate) hi: Vector<f64, D>,
    pub(crate) lo: Vector<f64, D>,
}

impl<const D: usize> Centre<D> {
    /// `origin + offset`, split exactly into `hi + lo` (Knuth's TwoSum).
    #[inline(always)]
    fn new(origin: Vector<f64, D>, offset: Vector<f64, D>) -> Self {
        let hi = origin + offset;
        // NaN where the sum overflowed; such an item's `H` is then NaN too, so it is
        // recomputed scaled, where these centres are not used.
        let lo = Vector(core::array::from_fn(|k| {
            let (a, b, h) = (origin[k], offset[k], hi[k]);
            let bv = h - a;
            (a - (h - bv)) + (b - bv)
        }));
        Centre { hi, lo }
    }

    /// The centroid, rounded.
    #[inline(always)]
    pub(crate) fn centroid(&self) -> Vector<f64, D> {
        self.hi
    }

    /// The lanes of `hi` and `lo`.
    #[inline(always)]
    fn quads<Q: BlockMath>(&self) -> ([Q; D], [Q; D]) {
        (
            core::array::from_fn(|a| Q::splat(self.hi[a])),
            core::array::from_fn(|a| Q::splat(self.lo[a])),
        )
    }
}

/// How a pass centres a coordinate: by `hi` alone (the rest corrected afterwards), or by
/// `hi` and then `lo`.
trait Centring {
    fn centred<Q: BlockMath>(x: Q, hi: Q, lo: Q) -> Q;
}

struct ByHi;

impl Centring for ByHi {
    #[inline(always)]
    fn centred<Q: BlockMath>(x: Q, hi: Q, _lo: Q) -> Q {
        x.sub(hi)
    }
}

struct Exactly;

impl Centring for Exactly {
    #[inline(always)]
    fn centred<Q: BlockMath>(x: Q, hi: Q, lo: Q) -> Q {
        x.sub(hi).sub(lo)
    }
}

/// The first point of `c` (`D` coordinates), or zeros for an empty set.
#[inline(always)]
fn first_point<T: Real, const D: usize>(c: &[T]) -> Vector<f64, D> {
    Vector(core::array::from_fn(|a| {
        c.get(a).map_or(0.0, |x| x.to_f64())
    }))
}

/// Weighted centroids of source and target, and the total weight.
#[inline(always)]
pub(crate) fn centroids<T: Real, const D: usize>(
    s: &[T],
    t: &[T],
    w: Option<&[T]>,
) -> (Centre<D>, Centre<D>, f64) {
    sums(Centroids::<T, D> { s, t }, w)
}

struct Centroids<'a, T, const D: usize> {
    s: &'a [T],
    t: &'a [T],
}

impl<T: Real, const D: usize> Pass<T> for Centroids<'_, T, D> {
    type Output = (Centre<D>, Centre<D>, f64);
    #[inline(always)]
    fn over<W: Weights, Q: BlockMath>(self, w: W) -> Self::Output {
        centroids_in::<T, D, W, Q>(self.s, self.t, w)
    }
}

/// The coordinate of `D`-dimensional points that value `k` of run `j` of a block holds:
/// a block's `P·D` values, taken as they lie in memory, `P` at a time (`x₀ y₀ z₀ x₁`,
/// `y₁ z₁ x₂ y₂`, `z₂ x₃ y₃ z₃` in 3D).
#[inline(always)]
const fn coordinate_of<const D: usize>(j: usize, k: usize) -> usize {
    (j * P + k) % D
}

/// The centroid sums take the values as they lie in memory, `P` consecutive values to a
/// quad, with each lane's shift and weight laid out to match ([`coordinate_of`]): sums need
/// no point's coordinates side by side, and the shuffles that would put them there cost as
/// much as the sums.
#[inline(always)]
fn centroids_in<T: Real, const D: usize, W: Weights, Q: BlockMath>(
    s: &[T],
    t: &[T],
    w: W,
) -> (Centre<D>, Centre<D>, f64) {
    let (os, ot) = (first_point::<T, D>(s), first_point::<T, D>(t));
    let laid_out = |o: Vector<f64, D>| -> [Q; D] {
        core::array::from_fn(|j| {
            Q::from_lanes(core::array::from_fn(|k| o[coordinate_of::<D>(j, k)]))
        })
    };
    let (qs, qt) = (laid_out(-os), laid_out(-ot));
    let zero = Q::splat(0.0);
    // `x − o` as `x · 1 + (−o)`: the same value (the product is exact), on the multiply
    // pipes, which this pass would leave idle while its additions queue on the add pipes
    // (about 1 % of a batch's time). Opaque, or the compiler folds it back into a subtraction.
    let one = core::hint::black_box(Q::splat(1.0));
    let (mut ss, mut st, mut sw) = ([zero; D], [zero; D], zero);
    let n = s.len() / D;
    let full = n / P;
    for b in 0..full {
        let (bs, bt) = (&s[b * P * D..][..P * D], &t[b * P * D..][..P * D]);
        for j in 0..D {
            let wj = Q::from_lanes(w.spread::<D>(b * P, j));
            ss[j] = ss[j].add(Q::run(&bs[j * P..]).mul_add(one, qs[j]).mul(wj));
            st[j] = st[j].add(Q::run(&bt[j * P..]).mul_add(one, qt[j]).mul(wj));
        }
        sw = sw.add(Q::from_lanes(w.block(b * P)));
    }
    // The last points, fewer than a block, one at a time (the same on every level).
    let (mut rs, mut rt, mut rw) = ([0.0; D], [0.0; D], 0.0);
    for i in full * P..n {
        let wi = w.at(i);
        for a in 0..D {
            rs[a] += (s[i * D + a].to_f64() - os[a]) * wi;
            rt[a] += (t[i * D + a].to_f64() - ot[a]) * wi;
        }
        rw += wi;
    }
    let total = sum(sw) + rw;
    let centre = |origin, acc: [Q; D], rest: [f64; D]| {
        let lanes = acc.map(Q::lanes);
        let offset = Vector(core::array::from_fn(|a| {
            let mut x = 0.0;
            for (j, l) in lanes.iter().enumerate() {
                for (k, v) in l.iter().enumerate() {
                    if coordinate_of::<D>(j, k) == a {
                        x += v;
                    }
                }
            }
            x + rest[a]
        }));
        Centre::new(origin, offset / total)
    };
    (centre(os, ss, rs), centre(ot, st, rt), total)
}

/// `H = Σ wᵢ (sᵢ − s̄)(tᵢ − t̄)ᵀ` for centres of total weight `total`.
#[inline(always)]
pub(crate) fn covariance<T: Real, const D: usize>(
    s: &[T],
    t: &[T],
    w: Option<&[T]>,
    cs: &Centre<D>,
    ct: &Centre<D>,
    total: f64,
) -> Mat<f64, D> {
    covariance_by_hi::<T, D>(s, t, w, cs, ct) - cs.lo.outer(ct.lo) * total
}

/// `H` with the points centred by `hi`, on the instruction set in use.
#[inline(always)]
fn covariance_by_hi<T: Real, const D: usize>(
    s: &[T],
    t: &[T],
    w: Option<&[T]>,
    cs: &Centre<D>,
    ct: &Centre<D>,
) -> Mat<f64, D> {
    sums(Covariance::<T, D> { s, t, cs, ct }, w)
}

struct Covariance<'a, T, const D: usize> {
    s: &'a [T],
    t: &'a [T],
    cs: &'a Centre<D>,
    ct: &'a Centre<D>,
}

impl<T: Real, const D: usize> Pass<T> for Covariance<'_, T, D> {
    type Output = Mat<f64, D>;
    #[inline(always)]
    fn over<W: Weights, Q: BlockMath>(self, w: W) -> Self::Output {
        covariance_in::<T, D, W, Q>(self.s, self.t, self.cs, self.ct, w)
    }
}

#[inline(always)]
fn covariance_in<T: Real, const D: usize, W: Weights, Q: BlockMath>(
    s: &[T],
    t: &[T],
    cs: &Centre<D>,
    ct: &Centre<D>,
    w: W,
) -> Mat<f64, D> {
    let (hs, _) = cs.quads::<Q>();
    let (ht, _) = ct.quads::<Q>();
    let mut acc = [[Q::splat(0.0); D]; D];
    for_blocks!(true, T, D, Q, s, t, w, |bs, bt, bw| {
        let ds: [Q; D] = core::array::from_fn(|a| bs[a].sub(hs[a]).mul(bw));
        let dt: [Q; D] = core::array::from_fn(|b| bt[b].sub(ht[b]));
        for a in 0..D {
            for b in 0..D {
                acc[a][b] = ds[a].mul_add(dt[b], acc[a][b]);
            }
        }
    });
    Mat(core::array::from_fn(|a| {
        core::array::from_fn(|b| sum(acc[a][b]))
    }))
}

/// `A − W‖b‖²` for a sum `A` of squares of values biased by `b` (weight `W`), or `None`
/// where it would cancel (the bias dominates): then the sum is taken again, exactly centred.
#[inline(always)]
fn unbiased(a: f64, total: f64, b: f64) -> Option<f64> {
    let bias = total * b;
    // False for a NaN sum too, which then takes the exact pass.
    (2.0 * bias <= a).then_some(a - bias)
}

/// `Σ wᵢ ‖sᵢ − s̄‖²`.
#[inline(always)]
pub(crate) fn source_variance<T: Real, const D: usize>(
    s: &[T],
    w: Option<&[T]>,
    cs: &Centre<D>,
    total: f64,
) -> f64 {
    let a = source_variance_pass::<T, D, ByHi>(s, w, cs);
    unbiased(a, total, cs.lo.norm_squared())
        .unwrap_or_else(|| source_variance_pass::<T, D, Exactly>(s, w, cs))
}

/// `Σ wᵢ ‖sᵢ − s̄‖²` with the source centred as `C` says, on the instruction set in use.
#[inline(always)]
fn source_variance_pass<T: Real, const D: usize, C: Centring>(
    s: &[T],
    w: Option<&[T]>,
    cs: &Centre<D>,
) -> f64 {
    let centring = PhantomData::<C>;
    sums(SourceVariance::<T, D, C> { s, cs, centring }, w)
}

struct SourceVariance<'a, T, const D: usize, C> {
    s: &'a [T],
    cs: &'a Centre<D>,
    centring: PhantomData<C>,
}

impl<T: Real, const D: usize, C: Centring> Pass<T> for SourceVariance<'_, T, D, C> {
    type Output = f64;
    #[inline(always)]
    fn over<W: Weights, Q: BlockMath>(self, w: W) -> f64 {
        source_variance_with::<T, D, C, W, Q>(self.s, self.cs, w)
    }
}

#[inline(always)]
fn source_variance_with<T: Real, const D: usize, C: Centring, W: Weights, Q: BlockMath>(
    s: &[T],
    cs: &Centre<D>,
    w: W,
) -> f64 {
    let (hs, ls) = cs.quads::<Q>();
    let mut acc = Q::splat(0.0);
    for_blocks!(false, T, D, Q, s, s, w, |bs, _bt, bw| {
        let mut sq = Q::splat(0.0);
        for a in 0..D {
            let d = C::centred(bs[a], hs[a], ls[a]);
            sq = d.mul_add(d, sq);
        }
        acc = acc.add(sq.mul(bw));
    });
    sum(acc)
}

/// `Σ wᵢ ‖(tᵢ − t̄) − M (sᵢ − s̄)‖²`: the residual of `x ↦ M x + b` with the optimal
/// `b = t̄ − M s̄`, from centred coordinates (uncentred ones would cancel far from the origin).
#[inline(always)]
pub(crate) fn residual<T: Real, const D: usize>(
    s: &[T],
    t: &[T],
    w: Option<&[T]>,
    m: &Mat<f64, D>,
    (cs, ct): (&Centre<D>, &Centre<D>),
    total: f64,
) -> f64 {
    let a = residual_pass::<T, D, ByHi>(s, t, w, m, cs, ct);
    // Centred by `hi`, every residual is off by `lo_t − M lo_s`.
    let bias = (ct.lo - *m * cs.lo).norm_squared();
    unbiased(a, total, bias).unwrap_or_else(|| residual_pass::<T, D, Exactly>(s, t, w, m, cs, ct))
}

/// The residual sum with the points centred as `C` says, on the instruction set in use.
#[inline(always)]
fn residual_pass<T: Real, const D: usize, C: Centring>(
    s: &[T],
    t: &[T],
    w: Option<&[T]>,
    m: &Mat<f64, D>,
    cs: &Centre<D>,
    ct: &Centre<D>,
) -> f64 {
    let centring = PhantomData::<C>;
    sums(
        Residual::<T, D, C> {
            s,
            t,
            m,
            cs,
            ct,
            centring,
        },
        w,
    )
}

struct Residual<'a, T, const D: usize, C> {
    s: &'a [T],
    t: &'a [T],
    m: &'a Mat<f64, D>,
    cs: &'a Centre<D>,
    ct: &'a Centre<D>,
    centring: PhantomData<C>,
}

impl<T: Real, const D: usize, C: Centring> Pass<T> for Residual<'_, T, D, C> {
    type Output = f64;
    #[inline(always)]
    fn over<W: Weights, Q: BlockMath>(self, w: W) -> f64 {
        residual_with::<T, D, C, W, Q>(self.s, self.t, self.m, self.cs, self.ct, w)
    }
}

#[inline(always)]
fn residual_with<T: Real, const D: usize, C: Centring, W: Weights, Q: BlockMath>(
    s: &[T],
    t: &[T],
    m: &Mat<f64, D>,
    cs: &Centre<D>,
    ct: &Centre<D>,
    w: W,
) -> f64 {
    // Negated, so that each `e − m·s` is one fused multiply-add.
    let m: [[Q; D]; D] = core::array::from_fn(|a| core::array::from_fn(|c| Q::splat(-m.0[a][c])));
    let (hs, ls) = cs.quads::<Q>();
    let (ht, lt) = ct.quads::<Q>();
    let mut acc = Q::splat(0.0);
    for_blocks!(false, T, D, Q, s, t, w, |bs, bt, bw| {
        let ds: [Q; D] = core::array::from_fn(|c| C::centred(bs[c], hs[c], ls[c]));
        let mut sq = Q::splat(0.0);
        for a in 0..D {
            let mut e = C::centred(bt[a], ht[a], lt[a]);
            for c in 0..D {
                e = m[a][c].mul_add(ds[c], e);
            }
            sq = e.mul_add(e, sq);
        }
        acc = acc.add(sq.mul(bw));
    });
    sum(acc)
}

/// `(Σ wᵢ ‖tᵢ − sᵢ‖², Σ wᵢ)`.
#[inline(always)]
pub(in crate::align) fn plain_residual<T: Real, const D: usize>(
    s: &[T],
    t: &[T],
    w: Option<&[T]>,
) -> (f64, f64) {
    sums(PlainResidual::<T, D> { s, t }, w)
}

struct PlainResidual<'a, T, const D: usize> {
    s: &'a [T],
    t: &'a [T],
}

impl<T: Real, const D: usize> Pass<T> for PlainResidual<'_, T, D> {
    type Output = (f64, f64);
    #[inline(always)]
    fn over<W: Weights, Q: BlockMath>(self, w: W) -> (f64, f64) {
        plain_residual_in::<T, D, W, Q>(self.s, self.t, w)
    }
}

#[inline(always)]
fn plain_residual_in<T: Real, const D: usize, W: Weights, Q: BlockMath>(
    s: &[T],
    t: &[T],
    w: W,
) -> (f64, f64) {
    let (mut acc, mut sw) = (Q::splat(0.0), Q::splat(0.0));
    for_blocks!(false, T, D, Q, s, t, w, |bs, bt, bw| {
        let mut sq = Q::splat(0.0);
        for a in 0..D {
            let e = bt[a].sub(bs[a]);
            sq = e.mul_add(e, sq);
        }
        acc = acc.add(sq.mul(bw));
        sw = sw.add(bw);
    });
    (sum(acc), sum(sw))
}
