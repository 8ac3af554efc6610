//! The sums over points behind alignment — centroids, cross-covariance, source variance and
//! residuals — in f64 whatever the input precision.
//!
//! Points are taken four at a time, one per lane: a block holds each coordinate of its four
//! points side by side (`x₀ x₁ x₂ x₃`, `y₀ …`), so every sum is lane-wise arithmetic on whole
//! blocks, and each lane keeps its own partial sums, which breaks the chain of dependent
//! additions. Where AVX2 is in use, full 3-D blocks go from the row-major input into lanes by
//! three whole-register loads and six shuffles (left to itself, the compiler mixed source and
//! target values in registers, spilled, and took about three times as long); elsewhere value
//! by value. Products are added by fused multiply-adds (one rounding each: FMA instructions
//! in the AVX2 copies, the C library's `fma` elsewhere, so every level rounds alike; half the
//! instructions of a multiply and an add). Loading is exact, so both give the same blocks,
//! and the lanes' partial sums are added up in a fixed order at the end: results do not
//! depend on the level or on the caller (one pair or a batch, any thread).

use super::weight;
use crate::lane::Real;
use crate::mat::{Mat, Vector};

/// Points per block: one per lane.
const P: usize = 4;

type Lanes = [f64; P];

/// The weights of an item, block by block. Unit weights are a type of their own so that the
/// products with them fold away.
trait Weights: Copy {
    /// The weights of the full block of points `first .. first + P`.
    fn block(self, first: usize) -> Lanes;
    /// The weight of point `i`.
    fn at(self, i: usize) -> f64;
    /// The weights of run `j` of the block of points `first .. first + P`, one per value
    /// as [`coordinate_of`] lays them out.
    #[inline(always)]
    fn spread<const D: usize>(self, first: usize, j: usize) -> Lanes {
        core::array::from_fn(|k| self.at(first + (j * P + k) / D))
    }
}

#[derive(Clone, Copy)]
struct Unit;

impl Weights for Unit {
    #[inline(always)]
    fn block(self, _first: usize) -> Lanes {
        [1.0; P]
    }
    #[inline(always)]
    fn spread<const D: usize>(self, _first: usize, _j: usize) -> Lanes {
        [1.0; P]
    }
    #[inline(always)]
    fn at(self, _i: usize) -> f64 {
        1.0
    }
}

impl<T: Real> Weights for &[T] {
    #[inline(always)]
    fn block(self, first: usize) -> Lanes {
        let w = &self[first..][..P];
        core::array::from_fn(|k| w[k].to_f64())
    }
    #[inline(always)]
    fn at(self, i: usize) -> f64 {
        weight(Some(self), i)
    }
}

/// Four f64 lanes and the lane-wise IEEE operations the sums use. Two kinds: plain arrays,
/// and (x86-64) AVX registers, in the AVX2 copies of the passes only: the compiler, left to vectorise the
/// arrays, packs the coordinates of one point into a register rather than one coordinate of
/// four points, and shuffles or spills at every step (three times as slow). Both kinds do the
/// same operations in the same order, so they give the same sums.
trait Quad: Copy {
    fn splat(x: f64) -> Self;
    fn from_lanes(l: Lanes) -> Self;
    fn lanes(self) -> Lanes;
    fn add(self, o: Self) -> Self;
    fn sub(self, o: Self) -> Self;
    fn mul(self, o: Self) -> Self;
    /// `self · o + c`, rounded once (a fused multiply-add: one instruction where AVX2's FMA
    /// is in use, a correctly rounded library call elsewhere, so every level gives the same
    /// sums).
    fn mul_add(self, o: Self, c: Self) -> Self;
    /// The full block of the `P·D` row-major coordinates `c`.
    #[inline(always)]
    fn block<T: Real, const D: usize>(c: &[T]) -> [Self; D] {
        by_value(c)
    }
    /// The first `P` values of `c`, as they lie.
    #[inline(always)]
    fn run<T: Real>(c: &[T]) -> Self {
        let c = &c[..P];
        Self::from_lanes(core::array::from_fn(|k| c[k].to_f64()))
    }
}

/// The full block of the `P·D` row-major coordinates `c`, value by value.
#[inline(always)]
fn by_value<Q: Quad, T: Real, const D: usize>(c: &[T]) -> [Q; D] {
    let c = &c[..P * D];
    core::array::from_fn(|a| Q::from_lanes(core::array::from_fn(|k| c[k * D + a].to_f64())))
}

impl Quad for Lanes {
    #[inline(always)]
    fn splat(x: f64) -> Self {
        [x; P]
    }
    #[inline(always)]
    fn from_lanes(l: Lanes) -> Self {
        l
    }
    #[inline(always)]
    fn lanes(self) -> Lanes {
        self
    }
    #[inline(always)]
    fn add(self, o: Self) -> Self {
        core::array::from_fn(|k| self[k] + o[k])
    }
    #[inline(always)]
    fn sub(self, o: Self) -> Self {
        core::array::from_fn(|k| self[k] - o[k])
    }
    #[inline(always)]
    fn mul(self, o: Self) -> Self {
        core::array::from_fn(|k| self[k] * o[k])
    }
    #[inline(always)]
    fn mul_add(self, o: Self, c: Self) -> Self {
        core::array::from_fn(|k| self[k].mul_add(o[k], c[k]))
    }
}

/// Runs `$pass::<T, D, [C,] W, Q>(args…, w)` with `W` [`Unit`] or the weight slice as `$w`
/// is, and `Q` the AVX registers inside a copy of the pass compiled for AVX2 where the level in
/// use has it (so callers compiled for any level get the fast sums), the plain arrays
/// otherwise; `C`, where given, is the pass's [`Centring`]. It returns from the function it
/// is in.
macro_rules! dispatch {
    ($w:ident, $pass:ident::<$t:ident, $d:ident $(; $c:ident)?>($($arg:ident: $ty:ty),*) -> $ret:ty) => {{
        #[cfg(target_arch = "x86_64")]
        {
            #[target_feature(enable = "avx2,fma")]
            fn avx2<$t: Real, const $d: usize, $($c: Centring,)? W: Weights>(
                $($arg: $ty,)* w: W
            ) -> $ret {
                $pass::<$t, $d, $($c,)? W, avx::Avx>($($arg,)* w)
            }

            // The same four-lane code with AVX-512VL's 32 registers, where the passes' constants
            // and blocks do not fit in AVX2's 16 (the residual pass holds M, two centres and
            // the block's six values).
            #[target_feature(enable = "avx2,fma,avx512f,avx512vl")]
            fn avx512<$t: Real, const $d: usize, $($c: Centring,)? W: Weights>(
                $($arg: $ty,)* w: W
            ) -> $ret {
                $pass::<$t, $d, $($c,)? W, avx::Avx>($($arg,)* w)
            }

            let level = crate::simd::simd_level();
            if level >= crate::simd::SimdLevel::Avx512 {
                // SAFETY: `simd_level` reports AVX-512 only when the CPU has AVX-512F and VL.
                #[allow(unsafe_code)]
                return match $w {
                    None => unsafe { avx512::<$t, $d, $($c,)? Unit>($($arg,)* Unit) },
                    Some(w) => unsafe { avx512::<$t, $d, $($c,)? &[$t]>($($arg,)* w) },
                };
            }
            if level >= crate::simd::SimdLevel::Avx2 {
                // SAFETY: `simd_level` reports AVX2 only when the running CPU has AVX2 and FMA.
                #[allow(unsafe_code)]
                return match $w {
                    None => unsafe { avx2::<$t, $d, $($c,)? Unit>($($arg,)* Unit) },
                    Some(w) => unsafe { avx2::<$t, $d, $($c,)? &[$t]>($($arg,)* w) },
                };
            }
        }
        match $w {
            None => $pass::<$t, $d, $($c,)? Unit, Lanes>($($arg,)* Unit),
            Some(w) => $pass::<$t, $d, $($c,)? &[$t], Lanes>($($arg,)* w),
        }
    }};
}

/// Runs `$body` with `$s`, `$t` (the blocks of source and target, `[Q; D]`) and `$w` (the
/// lanes' weights) bound to each block in turn. Lanes past the end of a partial last block
/// repeat that block's first point with weight 0, so every sum must carry a factor `w` (a
/// real point rather than 0, so that its centred values are as small as the data's and their
/// products cannot overflow into `inf · 0`). A macro rather than
/// a function taking a closure, so the body is always compiled inline.
macro_rules! for_blocks {
    ($prefetch:expr, $t_:ty, $d:expr, $q:ty, $src:expr, $tgt:expr, $wts:expr, |$s:ident, $t:ident, $w:ident| $body:block) => {{
        let (src, tgt, wts) = ($src, $tgt, $wts);
        let n = src.len() / $d;
        let full = n / P;
        for b in 0..full {
            if $prefetch {
                prefetch_following(src, b * P * $d);
                prefetch_following(tgt, b * P * $d);
            }
            let $s = <$q>::block::<$t_, $d>(&src[b * P * $d..]);
            let $t = <$q>::block::<$t_, $d>(&tgt[b * P * $d..]);
            let $w = <$q>::from_lanes(wts.block(b * P));
            $body
        }
        if full * P < n {
            let first = full * P;
            let m = n - first;
            let part = |c: &[$t_]| -> [$q; $d] {
                core::array::from_fn(|a| {
                    <$q>::from_lanes(core::array::from_fn(|k| {
                        c[(first + if k < m { k } else { 0 }) * $d + a].to_f64()
                    }))
                })
            };
            let ($s, $t) = (part(src), part(tgt));
            let $w = <$q>::from_lanes(core::array::from_fn(|k| {
                if k < m {
                    wts.at(first + k)
                } else {
                    0.0
                }
            }));
            $body
        }
    }};
}

/// Hints the CPU to fetch `offset` values past the end of `c` into the L1 cache: where the
/// next item of a batch lies, at the place being summed in this one. Passes over a batch are
/// otherwise bound by the wait for each item's first touch; the hint is given in the
/// covariance pass, whose data are already in L1, so the next item arrives while it computes.
/// Only a hint: the address is never read, and outside the batch it costs nothing but a slot.
#[inline(always)]
fn prefetch_following<T>(c: &[T], offset: usize) {
    #[cfg(target_arch = "x86_64")]
    // SAFETY: a prefetch reads nothing and cannot fault, whatever the address (SSE, which
    // every x86-64 CPU has).
    #[allow(unsafe_code)]
    unsafe {
        use core::arch::x86_64::{_mm_prefetch, _MM_HINT_T0};
        _mm_prefetch::<_MM_HINT_T0>(c.as_ptr().wrapping_add(c.len() + offset).cast());
    }
    #[cfg(not(target_arch = "x86_64"))]
    let _ = (c, offset);
}

/// `(l₀ + l₁) + (l₂ + l₃)`: the one order in which a quad's lanes are added up.
#[inline(always)]
fn sum<Q: Quad>(q: Q) -> f64 {
    let l = q.lanes();
    (l[0] + l[1]) + (l[2] + l[3])
}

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
    fn quads<Q: Quad>(&self) -> ([Q; D], [Q; D]) {
        (
            core::array::from_fn(|a| Q::splat(self.hi[a])),
            core::array::from_fn(|a| Q::splat(self.lo[a])),
        )
    }
}

/// How a pass centres a coordinate: by `hi` alone (the rest corrected afterwards), or by
/// `hi` and then `lo`.
trait Centring {
    fn centred<Q: Quad>(x: Q, hi: Q, lo: Q) -> Q;
}

struct ByHi;

impl Centring for ByHi {
    #[inline(always)]
    fn centred<Q: Quad>(x: Q, hi: Q, _lo: Q) -> Q {
        x.sub(hi)
    }
}

struct Exactly;

impl Centring for Exactly {
    #[inline(always)]
    fn centred<Q: Quad>(x: Q, hi: Q, lo: Q) -> Q {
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
    dispatch!(w, centroids_in::<T, D>(s: &[T], t: &[T]) -> (Centre<D>, Centre<D>, f64))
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
fn centroids_in<T: Real, const D: usize, W: Weights, Q: Quad>(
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

/// The passes, each with its instruction set chosen (`dispatch!` returns from the function
/// it is in, so each gets one of its own).
#[inline(always)]
fn covariance_by_hi<T: Real, const D: usize>(
    s: &[T],
    t: &[T],
    w: Option<&[T]>,
    cs: &Centre<D>,
    ct: &Centre<D>,
) -> Mat<f64, D> {
    dispatch!(w, covariance_in::<T, D>(
        s: &[T],
        t: &[T],
        cs: &Centre<D>,
        ct: &Centre<D>
    ) -> Mat<f64, D>)
}

#[inline(always)]
fn covariance_in<T: Real, const D: usize, W: Weights, Q: Quad>(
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
    dispatch!(w, source_variance_with::<T, D; C>(s: &[T], cs: &Centre<D>) -> f64)
}

#[inline(always)]
fn source_variance_with<T: Real, const D: usize, C: Centring, W: Weights, Q: Quad>(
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
    dispatch!(w, residual_with::<T, D; C>(
        s: &[T],
        t: &[T],
        m: &Mat<f64, D>,
        cs: &Centre<D>,
        ct: &Centre<D>
    ) -> f64)
}

#[inline(always)]
fn residual_with<T: Real, const D: usize, C: Centring, W: Weights, Q: Quad>(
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
pub(super) fn plain_residual<T: Real, const D: usize>(
    s: &[T],
    t: &[T],
    w: Option<&[T]>,
) -> (f64, f64) {
    dispatch!(w, plain_residual_in::<T, D>(s: &[T], t: &[T]) -> (f64, f64))
}

#[inline(always)]
fn plain_residual_in<T: Real, const D: usize, W: Weights, Q: Quad>(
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

/// A reference point set centred once for many frames: its weighted, centred coordinates
/// `wᵢ r′ᵢ` in f64, full blocks side by side by coordinate (`P` values of `x`, then of `y`,
/// …: the lanes the frame's blocks meet), then the last points row by row.
#[derive(Clone, Debug)]
pub(crate) struct Reference<const D: usize> {
    pub(crate) weighted: Vec<f64>,
    pub(crate) centre: Centre<D>,
    pub(crate) total: f64,
    /// `Σ wᵢ ‖r′ᵢ‖²`.
    pub(crate) variance: f64,
    /// `Σ wᵢ r′ᵢ`: zero but for rounding, which the frames' `H` takes out.
    pub(crate) first: Vector<f64, D>,
}

impl<const D: usize> Reference<D> {
    /// `r′ᵢ = (rᵢ − hi) − lo`, accurate to the rounding of the centred value itself.
    pub(crate) fn new<T: Real>(r: &[T], w: Option<&[T]>) -> Result<Self, crate::error::Error> {
        let (centre, _, total) = centroids::<T, D>(r, r, w);
        let n = r.len() / D;
        let full = n / P;
        let mut weighted = crate::alloc::with_capacity(n * D)?;
        weighted.resize(n * D, 0.0);
        let (mut variance, mut first) = (0.0, Vector::<f64, D>::zero());
        for i in 0..n {
            let wi = weight(w, i);
            for a in 0..D {
                let c = (r[i * D + a].to_f64() - centre.hi[a]) - centre.lo[a];
                let slot = if i < full * P {
                    (i / P * D + a) * P + i % P
                } else {
                    i * D + a
                };
                weighted[slot] = wi * c;
                variance += wi * c * c;
                first.0[a] += wi * c;
            }
        }
        Ok(Reference {
            weighted,
            centre,
            total,
            variance,
            first,
        })
    }
}

/// Blocks summed apart in [`frame_sums`] before they are added to the totals.
pub(crate) const FRAME_RUN: usize = 64;

/// The sums of one frame `x` against a [`Reference`]: `(Σ wᵢ xᵢ, Σ wᵢ ‖xᵢ‖², Σ xᵢ (wᵢ r′ᵢ)ᵀ)`,
/// in one pass over the frame, uncentred (the caller bounds what that costs).
#[inline(always)]
pub(crate) fn frame_sums<T: Real, const D: usize>(
    x: &[T],
    w: Option<&[T]>,
    reference: &[f64],
) -> (Vector<f64, D>, f64, Mat<f64, D>) {
    dispatch!(w, frame_sums_in::<T, D>(x: &[T], reference: &[f64]) -> (Vector<f64, D>, f64, Mat<f64, D>))
}

#[inline(always)]
fn frame_sums_in<T: Real, const D: usize, W: Weights, Q: Quad>(
    x: &[T],
    reference: &[f64],
    w: W,
) -> (Vector<f64, D>, f64, Mat<f64, D>) {
    let zero = Q::splat(0.0);
    let (mut sx, mut sq, mut h) = ([zero; D], zero, [[zero; D]; D]);
    let n = x.len() / D;
    let full = n / P;
    // Runs of FRAME_RUN blocks are summed apart and then added up, so that each sum rounds
    // to (FRAME_RUN + n / (P·FRAME_RUN) + 8) ε of its terms rather than to n ε: the bound the
    // frames check their results against (`align::frames`).
    for start in (0..full).step_by(FRAME_RUN) {
        let (mut rx, mut rq, mut rh) = ([zero; D], zero, [[zero; D]; D]);
        for b in start..full.min(start + FRAME_RUN) {
            let bx = Q::block::<T, D>(&x[b * P * D..]);
            let bw = Q::from_lanes(w.block(b * P));
            let r = &reference[b * P * D..][..P * D];
            // Fused multiply-adds: one instruction each on the AVX2 level, fewer roundings
            // than the bound allows for, and the same on every level (`Quad::mul_add`).
            let mut q = bx[0].mul(bx[0]);
            for a in 0..D {
                rx[a] = rx[a].add(bx[a].mul(bw));
                if a > 0 {
                    q = bx[a].mul_add(bx[a], q);
                }
                for c in 0..D {
                    rh[a][c] = bx[a].mul_add(Q::run(&r[c * P..]), rh[a][c]);
                }
            }
            rq = q.mul_add(bw, rq);
        }
        for a in 0..D {
            sx[a] = sx[a].add(rx[a]);
            for c in 0..D {
                h[a][c] = h[a][c].add(rh[a][c]);
            }
        }
        sq = sq.add(rq);
    }
    // The last points, fewer than a block, one at a time (the same on every level).
    let (mut rx, mut rq, mut rh) = ([0.0; D], 0.0, [[0.0; D]; D]);
    for i in full * P..n {
        let wi = w.at(i);
        let mut q = 0.0;
        for a in 0..D {
            let v = x[i * D + a].to_f64();
            rx[a] += v * wi;
            q += v * v;
            for c in 0..D {
                rh[a][c] += v * reference[i * D + c];
            }
        }
        rq += q * wi;
    }
    (
        Vector(core::array::from_fn(|a| sum(sx[a]) + rx[a])),
        sum(sq) + rq,
        Mat(core::array::from_fn(|a| {
            core::array::from_fn(|c| sum(h[a][c]) + rh[a][c])
        })),
    )
}

#[cfg(target_arch = "x86_64")]
#[allow(unsafe_code)]
mod avx {
    use super::{by_value, Lanes, Quad, P};
    use crate::lane::Real;
    use core::any::TypeId;
    use core::arch::x86_64::*;

    /// Four lanes in an AVX register. Made only inside the copies of the passes that
    /// [`dispatch!`] compiles for AVX2 and calls on a CPU that has it: that is what makes
    /// the intrinsics below sound.
    #[derive(Clone, Copy)]
    pub(super) struct Avx(__m256d);

    // SAFETY (every `unsafe` block below): an `Avx` exists only where the CPU has AVX2 (see
    // the type), and the pointers are to arrays of the lengths read or written.
    impl Quad for Avx {
        #[inline(always)]
        fn splat(x: f64) -> Self {
            Self::from_lanes([x; P])
        }
        // Plain moves between the register and the array (not intrinsics, which would not
        // be inlined into the callers of these trait methods).
        #[inline(always)]
        fn from_lanes(l: Lanes) -> Self {
            Avx(unsafe { core::mem::transmute::<Lanes, __m256d>(l) })
        }
        #[inline(always)]
        fn lanes(self) -> Lanes {
            unsafe { core::mem::transmute::<__m256d, Lanes>(self.0) }
        }
        #[inline(always)]
        fn add(self, o: Self) -> Self {
            Avx(unsafe { _mm256_add_pd(self.0, o.0) })
        }
        #[inline(always)]
        fn sub(self, o: Self) -> Self {
            Avx(unsafe { _mm256_sub_pd(self.0, o.0) })
        }
        #[inline(always)]
        fn mul(self, o: Self) -> Self {
            Avx(unsafe { _mm256_mul_pd(self.0, o.0) })
        }
        #[inline(always)]
        fn mul_add(self, o: Self, c: Self) -> Self {
            Avx(unsafe { _mm256_fmadd_pd(self.0, o.0, c.0) })
        }
        #[inline(always)]
        fn run<T: Real>(c: &[T]) -> Self {
            let (t, p) = (TypeId::of::<T>(), c[..P].as_ptr());
            if t == TypeId::of::<f64>() {
                Avx(unsafe { _mm256_loadu_pd(p.cast::<f64>()) })
            } else if t == TypeId::of::<f32>() {
                Avx(unsafe { _mm256_cvtps_pd(_mm_loadu_ps(p.cast::<f32>())) })
            } else {
                Self::from_lanes(core::array::from_fn(|k| c[k].to_f64()))
            }
        }
        /// 3-D blocks of f32 or f64 by whole-register loads and shuffles; others lane by lane.
        #[inline(always)]
        fn block<T: Real, const D: usize>(c: &[T]) -> [Self; D] {
            let (t, p) = (TypeId::of::<T>(), c[..P * D].as_ptr());
            let r = if D == 3 && t == TypeId::of::<f64>() {
                let p = p.cast::<f64>();
                unsafe {
                    [
                        _mm256_loadu_pd(p),
                        _mm256_loadu_pd(p.add(4)),
                        _mm256_loadu_pd(p.add(8)),
                    ]
                }
            } else if D == 3 && t == TypeId::of::<f32>() {
                let p = p.cast::<f32>();
                let f = |i| unsafe { _mm256_cvtps_pd(_mm_loadu_ps(p.add(i))) };
                [f(0), f(4), f(8)]
            } else {
                return by_value(c);
            };
            let l = unsafe { lanes(r) };
            core::array::from_fn(|a| Avx(l[a]))
        }
    }

    /// From `r0 = x₀ y₀ z₀ x₁`, `r1 = y₁ z₁ x₂ y₂`, `r2 = z₂ x₃ y₃ z₃` to the lanes
    /// `x₀ x₁ x₂ x₃`, `y₀ y₁ y₂ y₃`, `z₀ z₁ z₂ z₃`.
    #[target_feature(enable = "avx2")]
    #[inline]
    unsafe fn lanes([r0, r1, r2]: [__m256d; 3]) -> [__m256d; 3] {
        let a = _mm256_permute2f128_pd(r0, r1, 0x30); // x₀ y₀ | x₂ y₂
        let b = _mm256_permute2f128_pd(r0, r2, 0x21); // z₀ x₁ | z₂ x₃
        let c = _mm256_blend_pd(r1, r2, 0b1100); // y₁ z₁ | y₃ z₃
        [
            _mm256_blend_pd(a, b, 0b1010),
            _mm256_shuffle_pd(a, c, 0b0101),
            _mm256_blend_pd(b, c, 0b1010),
        ]
    }
}
