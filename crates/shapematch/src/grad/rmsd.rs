//! The RMSD's gradient by the envelope theorem (derivations/gradients.md, section 1).
//!
//! The fit is optimal, so the RMSD's derivative is its partial derivative at the fit: with
//! ρᵢ = y′ᵢ − M x′ᵢ over the points less their centroids (two passes in f64, each centroid
//! an unevaluated sum: formed from the points and the forward's t, or from one rounded
//! centroid, ρᵢ would carry the offset's rounding, |t| ε, into every point's gradient),
//! M = c R, W = Σ wᵢ and e the RMSD,
//! ∂e/∂yᵢ = wᵢ ρᵢ / (W e), ∂e/∂xᵢ = −wᵢ Mᵀρᵢ / (W e), ∂e/∂wᵢ = (‖ρᵢ‖² − e²) / (2 W e),
//! and 0 where e = 0. No singular values, no rotation derivative: one read of the points and
//! one write of their gradient, in f64 and rounded once.

use rayon::prelude::*;

#[cfg(target_arch = "x86_64")]
use crate::align::Avx;
use crate::align::{Block, BlockMath, P};
use crate::alloc::filled;
use crate::lane::Real;
use crate::simd::{dispatch, Isa, Kernel, SimdLevel};
use crate::threads::{install, items_per_job};
use crate::Error;

use super::moments::{centroid, Centroid};

/// Each item's fit as the forward returned it, and the loss's derivative in its RMSD.
pub struct RmsdFits<'a, T> {
    /// `c R` of each item, row-major (`B·D·D`).
    pub linear: &'a [T],
    /// The RMSD of each item (`B`): the batch's size.
    pub rmsd: &'a [T],
    /// ∂L/∂e of each item (`B`).
    pub upstream: &'a [T],
    /// The rest of the alignment's derivative, where the loss uses its rotation, translation
    /// or scale (`align_terms_len(D)` values per item), or `None` for the RMSD's alone.
    pub align: Option<&'a [f64]>,
}

/// Values per item of [`RmsdFits::align`]: H̄ = ∂L/∂H row-major (`D·D`), the centroids'
/// own derivatives x̄̄ and ȳ̄ (`D` each), and `k c`, the scale's
/// coefficient of −2 wᵢ x′ᵢ (derivations/gradients.md, sections 3 and 4). Every point then
/// gains ∂L/∂xᵢ += wᵢ (H̄ y′ᵢ − 2 k c x′ᵢ + x̄̄ / W), ∂L/∂yᵢ += wᵢ (H̄ᵀ x′ᵢ + ȳ̄ / W),
/// ∂L/∂wᵢ += x′ᵢᵀ H̄ y′ᵢ − k c ‖x′ᵢ‖² + (x′ᵢ · x̄̄ + y′ᵢ · ȳ̄) / W.
pub const fn align_terms_len(d: usize) -> usize {
    2 * d + d * d + 1
}

/// Where the gradients go, each as long as its input (`None`: not wanted). An input shared by
/// the batch (one point set or weight vector for all items) gets the sum over the items.
pub struct Gradients<'a, T> {
    /// ∂L/∂source.
    pub source: Option<&'a mut [T]>,
    /// ∂L/∂target.
    pub target: Option<&'a mut [T]>,
    /// ∂L/∂weights.
    pub weights: Option<&'a mut [T]>,
}

/// Where one job puts one input's gradient: its items' own slice, its own sum over its
/// items (a shared input's, added in job order afterwards), or nowhere.
enum Sink<'a, T> {
    Skip,
    Write(&'a mut [T]),
    Add(Vec<f64>),
}

impl<T: Real> Sink<'_, T> {
    fn wanted(&self) -> bool {
        !matches!(self, Sink::Skip)
    }

    /// A block's values (`W` per point: a point's coordinates, or one for its weight), its
    /// first `len` points, into the sink from point `first` of the item at `item` within the
    /// job (for a per-item sink; a shared one adds at `first` of its sum).
    #[inline(always)]
    fn put_points<Q: BlockMath, const W: usize>(
        &mut self,
        (item, n): (usize, usize),
        (first, len): (usize, usize),
        block: [Q; W],
    ) {
        match self {
            Sink::Skip => {}
            Sink::Write(out) => {
                let out = &mut out[(item * n + first) * W..][..len * W];
                if len == P {
                    Q::store::<T, W>(block, out);
                } else {
                    for (a, q) in block.iter().enumerate() {
                        for (l, v) in q.lanes().into_iter().take(len).enumerate() {
                            out[l * W + a] = T::splat(v);
                        }
                    }
                }
            }
            Sink::Add(sum) => {
                let sum = &mut sum[first * W..][..len * W];
                for (a, q) in block.iter().enumerate() {
                    for (l, v) in q.lanes().into_iter().take(len).enumerate() {
                        sum[l * W + a] += v;
                    }
                }
            }
        }
    }
}

struct Job<'a, T> {
    first: usize,
    count: usize,
    sinks: [Sink<'a, T>; 3],
}

fn mismatch(buffer: &str, expected: usize, got: usize) -> Error {
    Error::BufferLength {
        buffer: buffer.into(),
        expected,
        got,
    }
}

/// The gradient of `Σ_b upstream_b · rmsd_b` in the source, target and weights of a batch of
/// `B` items of `n` points in `D` dimensions (each input one per item or one for all, the
/// weights optional), from the forward's fits.
///
/// A shared input's sum over the items runs over fixed jobs of whole items (set by `n`
/// alone), then in job order, so the bits do not depend on the number of threads.
///
/// # Errors
/// [`Error::BufferLength`] when a buffer does not match `n`, `D` and the batch;
/// [`Error::OutOfMemory`] when the shared sums cannot be allocated.
pub fn rmsd_gradient<T: Real, const D: usize>(
    source: &[T],
    target: &[T],
    weights: Option<&[T]>,
    n: usize,
    fits: RmsdFits<'_, T>,
    out: Gradients<'_, T>,
) -> Result<(), Error> {
    let items = fits.rmsd.len();
    // Whether an input is one for the whole batch (a batch of one counts as per item).
    let is_shared = |buffer: &str, got: usize, one: usize| {
        if got == items * one {
            Ok(false)
        } else if got == one {
            Ok(true)
        } else {
            Err(mismatch(buffer, items * one, got))
        }
    };
    let shared = [
        is_shared("source", source.len(), n * D)?,
        is_shared("target", target.len(), n * D)?,
        weights.map_or(Ok(false), |w| is_shared("weights", w.len(), n))?,
    ];
    for (name, got, one) in [
        ("linear", fits.linear.len(), D * D),
        ("upstream", fits.upstream.len(), 1),
        (
            "align terms",
            fits.align.map_or(items * align_terms_len(D), <[f64]>::len),
            align_terms_len(D),
        ),
    ] {
        if got != items * one {
            return Err(mismatch(name, items * one, got));
        }
    }
    let inputs = [source.len(), target.len(), weights.map_or(0, <[T]>::len)];
    let outputs = [out.source, out.target, out.weights];
    for (k, name) in ["source gradient", "target gradient", "weights gradient"]
        .into_iter()
        .enumerate()
    {
        match &outputs[k] {
            Some(g) if g.len() != inputs[k] || (k == 2 && weights.is_none()) => {
                return Err(mismatch(name, inputs[k], g.len()))
            }
            _ => {}
        }
    }
    if items == 0 || n == 0 {
        return Ok(());
    }
    // The shared inputs' gradients are written after the jobs' sums; the others by the jobs.
    let mut totals: [Option<&mut [T]>; 3] = [None, None, None];
    let mut per_item: [Option<&mut [T]>; 3] = [None, None, None];
    for (k, g) in outputs.into_iter().enumerate() {
        if shared[k] {
            totals[k] = g;
        } else {
            per_item[k] = g;
        }
    }
    let lens = [n * D, n * D, n];
    let per_job = items_per_job(n);
    let mut jobs = Vec::new();
    let mut first = 0;
    while first < items {
        let count = per_job.min(items - first);
        let mut sinks = [Sink::Skip, Sink::Skip, Sink::Skip];
        for k in 0..3 {
            if totals[k].is_some() {
                sinks[k] = Sink::Add(filled(0.0, lens[k])?);
            } else if let Some(rest) = per_item[k].take() {
                let (head, tail) = rest.split_at_mut(count * lens[k]);
                sinks[k] = Sink::Write(head);
                per_item[k] = Some(tail);
            }
        }
        jobs.push(Job {
            first,
            count,
            sinks,
        });
        first += count;
    }
    let inputs = Inputs {
        source,
        target,
        weights,
        fits: &fits,
        shared,
        n,
    };
    let run = |job: &mut Job<'_, T>| {
        dispatch(JobKernel::<T, D> {
            job,
            inputs: &inputs,
        })
    };
    if jobs.len() == 1 {
        run(&mut jobs[0]);
    } else {
        install(|| jobs.par_iter_mut().for_each(run));
    }
    for (k, total) in totals.iter_mut().enumerate() {
        let Some(out) = total.as_deref_mut() else {
            continue;
        };
        let mut sum = vec![0.0f64; 0];
        for job in &mut jobs {
            if let Sink::Add(part) = core::mem::replace(&mut job.sinks[k], Sink::Skip) {
                if sum.is_empty() {
                    sum = part;
                } else {
                    sum.iter_mut().zip(&part).for_each(|(a, b)| *a += b);
                }
            }
        }
        out.iter_mut()
            .zip(&sum)
            .for_each(|(o, v)| *o = T::splat(*v));
    }
    Ok(())
}

/// What every job reads.
struct Inputs<'a, 'f, T> {
    source: &'a [T],
    target: &'a [T],
    weights: Option<&'a [T]>,
    fits: &'f RmsdFits<'a, T>,
    shared: [bool; 3],
    n: usize,
}

/// One job's items, compiled for the best instruction set (the point loop's blocks
/// vectorise; the operations and their order are the same at every level).
struct JobKernel<'j, 'a, 'i, 'f, T, const D: usize> {
    job: &'j mut Job<'a, T>,
    inputs: &'j Inputs<'i, 'f, T>,
}

impl<T: Real, const D: usize> Kernel for JobKernel<'_, '_, '_, '_, T, D> {
    type Output = ();

    #[inline(always)]
    fn run<S: Isa>(self) {
        #[cfg(target_arch = "x86_64")]
        if S::LEVEL >= SimdLevel::Avx2 {
            return job_items::<T, D, Avx>(self.job, self.inputs);
        }
        job_items::<T, D, Block>(self.job, self.inputs);
    }
}

/// The job's items on blocks `Q`.
#[inline(always)]
fn job_items<T: Real, const D: usize, Q: BlockMath>(
    job: &mut Job<'_, T>,
    inputs: &Inputs<'_, '_, T>,
) {
    let Inputs {
        source,
        target,
        weights,
        fits,
        shared,
        n,
    } = *inputs;
    let lens = [n * D, n * D, n];
    let total_of = |ws: Option<&[T]>| ws.map_or(n as f64, |w| w.iter().map(|v| v.to_f64()).sum());
    // Weights shared by the batch (or none) have one total for the job.
    let shared_total = (weights.is_none() || shared[2]).then(|| total_of(weights.map(|w| &w[..n])));
    // A reference shared by the batch (with its weights) has one centroid.
    let shared_yc = shared_total
        .filter(|_| shared[1])
        .map(|total| centroid::<T, D>(&target[..n * D], weights.map(|w| &w[..n]), total));
    for i in 0..job.count {
        let item = job.first + i;
        let at = |k: usize| if shared[k] { 0 } else { item * lens[k] };
        let xs = &source[at(0)..][..n * D];
        let ys = &target[at(1)..][..n * D];
        let ws = weights.map(|w| &w[at(2)..][..n]);
        let m: [[f64; D]; D] = core::array::from_fn(|a| {
            core::array::from_fn(|c| fits.linear[(item * D + a) * D + c].to_f64())
        });
        let e = fits.rmsd[item].to_f64();
        let total = shared_total.unwrap_or_else(|| total_of(ws));
        // ρ and e in units of a power of two near e (an exact rescaling): 1/e, ‖ρ‖² and e²
        // leave f64's range at the ends of the input's otherwise.
        let s = unit_of(e);
        let k = if e > 0.0 {
            fits.upstream[item].to_f64() / (e * s * total)
        } else {
            0.0
        };
        let extra = fits.align.map(|a| {
            let row = &a[item * align_terms_len(D)..][..align_terms_len(D)];
            AlignTerms::<D>::of(row, total)
        });
        let xc = centroid::<T, D>(xs, ws, total);
        let yc = match shared_yc {
            Some(c) => c,
            None => centroid::<T, D>(ys, ws, total),
        };
        let [sx, sy, sw] = &mut job.sinks;
        let fit = (&m, (&xc, &yc), extra.as_ref());
        point_terms::<T, D, Q>(xs, ys, ws, fit, (k, e * s, s), (i, [sx, sy, sw]));
    }
}

/// A power of two near 1/e (1 where e is 0 or not finite), within 2^±1000 so that it and
/// its inverse are normal numbers.
fn unit_of(e: f64) -> f64 {
    if e > 0.0 && e.is_finite() {
        2.0f64.powi(-(e.log2().floor() as i32).clamp(-1000, 1000))
    } else {
        1.0
    }
}

/// One item's [`RmsdFits::align`] row, the centroids' derivatives divided by W.
struct AlignTerms<const D: usize> {
    h: [[f64; D]; D],
    gxc: [f64; D],
    gyc: [f64; D],
    kc: f64,
}

impl<const D: usize> AlignTerms<D> {
    fn of(row: &[f64], total: f64) -> Self {
        let at = |k: usize| row[k];
        AlignTerms {
            h: core::array::from_fn(|a| core::array::from_fn(|c| at(a * D + c))),
            gxc: core::array::from_fn(|a| at(D * D + a) / total),
            gyc: core::array::from_fn(|a| at(D + D * D + a) / total),
            kc: at(2 * D + D * D),
        }
    }
}

/// One item's constants on blocks: M, the centroids, `k`, `e`, `s` and the alignment's
/// terms.
struct Consts<'c, Q, const D: usize> {
    m: [[Q; D]; D],
    xc: &'c Centroid<D>,
    yc: &'c Centroid<D>,
    k: Q,
    e: Q,
    s: Q,
    half_k: Q,
    /// 1/s, exact (s is a power of two within 2^±1000): a product by it is the quotient.
    inv_s: Q,
    extra: Option<ExtraQ<Q, D>>,
}

/// [`AlignTerms`] on blocks.
struct ExtraQ<Q, const D: usize> {
    h: [[Q; D]; D],
    gxc: [Q; D],
    gyc: [Q; D],
    kc: Q,
    two_kc: Q,
}

/// One block's gradients: the source's and target's coordinates and the weights'.
struct Terms<Q, const D: usize> {
    x: [Q; D],
    y: [Q; D],
    w: Q,
}

/// One item's terms, with ρ = (y′ − M x′) s and `e` e s (in units of [`unit_of`]): k w ρ,
/// −k w Mᵀρ and k (‖ρ‖² − e²) / 2s into the target's, source's and weights' sinks, four
/// points at a time on the alignment's blocks `Q` (its AVX2 loads and stores take the
/// coordinates apart by axis), a short last block from copies of its first point.
#[inline(always)]
fn point_terms<T: Real, const D: usize, Q: BlockMath>(
    xs: &[T],
    ys: &[T],
    ws: Option<&[T]>,
    (m, (xc, yc), extra): (
        &[[f64; D]; D],
        (&Centroid<D>, &Centroid<D>),
        Option<&AlignTerms<D>>,
    ),
    (k, e, s): (f64, f64, f64),
    (item, [sx, sy, sw]): (usize, [&mut Sink<'_, T>; 3]),
) {
    let n = xs.len() / D;
    let want = (sx.wanted(), sw.wanted());
    let q = |v: f64| Q::splat(v);
    let c = Consts {
        m: m.map(|r| r.map(q)),
        xc,
        yc,
        k: q(k),
        e: q(e),
        s: q(s),
        half_k: q(0.5 * k),
        inv_s: q(1.0 / s),
        extra: extra.map(|t| ExtraQ {
            h: t.h.map(|r| r.map(q)),
            gxc: t.gxc.map(q),
            gyc: t.gyc.map(q),
            kc: q(t.kc),
            two_kc: q(2.0 * t.kc),
        }),
    };
    let full = n / P;
    for b in 0..full {
        let at = b * P * D;
        let (x, y) = (Q::block::<T, D>(&xs[at..]), Q::block::<T, D>(&ys[at..]));
        let w = ws.map(|w| Q::run(&w[b * P..]));
        let g = block_terms(&c, x, y, w, want);
        put(&mut [sx, sy, sw], (item, n), (b * P, P), g);
    }
    if full * P < n {
        let first = full * P;
        let len = n - first;
        let part = |v: &[T]| -> [Q; D] {
            core::array::from_fn(|a| {
                Q::from_lanes(core::array::from_fn(|l| {
                    v[(first + if l < len { l } else { 0 }) * D + a].to_f64()
                }))
            })
        };
        let w = ws.map(|w| {
            Q::from_lanes(core::array::from_fn(|l| {
                w[first + if l < len { l } else { 0 }].to_f64()
            }))
        });
        let g = block_terms(&c, part(xs), part(ys), w, want);
        put(&mut [sx, sy, sw], (item, n), (first, len), g);
    }
}

/// Section 1's terms (and the alignment's, where given) of one block of points `x`, `y`
/// with weights `w` (`None`: 1), in the order of operations of the scalar reference: each
/// sum from its first term, products and sums rounded apart. `want`: the source's and the
/// weights' gradients (the target's is formed anyway: it is ρ's next step). Plain loops
/// throughout: a closure's body can be left out of the dispatched copy, and the block
/// operations in it with it.
#[inline(always)]
fn block_terms<Q: BlockMath, const D: usize>(
    c: &Consts<'_, Q, D>,
    x: [Q; D],
    y: [Q; D],
    w: Option<Q>,
    (want_x, want_w): (bool, bool),
) -> Terms<Q, D> {
    let (x, y) = (c.xc.centre_block(x), c.yc.centre_block(y));
    let kw = match w {
        Some(w) => c.k.mul(w),
        None => c.k,
    };
    let zero = Q::splat(0.0);
    let mut rho = [zero; D];
    for a in 0..D {
        let mut v = c.m[a][0].mul(x[0]);
        for j in 1..D {
            v = v.add(c.m[a][j].mul(x[j]));
        }
        rho[a] = y[a].sub(v).mul(c.s);
    }
    let mut gy = [zero; D];
    for a in 0..D {
        gy[a] = kw.mul(rho[a]);
        if let Some(t) = &c.extra {
            // + wᵢ (H̄ᵀ x′ᵢ + ȳ̄ / W), on top of the RMSD's term.
            let mut v = t.gyc[a];
            for j in 0..D {
                v = v.add(t.h[j][a].mul(x[j]));
            }
            gy[a] = gy[a].add(match w {
                Some(w) => w.mul(v),
                None => v,
            });
        }
    }
    let mut gx = [zero; D];
    if want_x {
        let minus_kw = zero.sub(kw);
        for a in 0..D {
            // −k w Mᵀρ.
            let mut back = c.m[0][a].mul(rho[0]);
            for j in 1..D {
                back = back.add(c.m[j][a].mul(rho[j]));
            }
            gx[a] = minus_kw.mul(back);
            if let Some(t) = &c.extra {
                // + wᵢ (H̄ y′ᵢ − 2 k c x′ᵢ + x̄̄ / W).
                let mut v = t.gxc[a].sub(t.two_kc.mul(x[a]));
                for j in 0..D {
                    v = v.add(t.h[a][j].mul(y[j]));
                }
                gx[a] = gx[a].add(match w {
                    Some(w) => w.mul(v),
                    None => v,
                });
            }
        }
    }
    let mut gw = zero;
    if want_w {
        let mut norm = rho[0].mul(rho[0]);
        for r in &rho[1..] {
            norm = norm.add(r.mul(*r));
        }
        gw = c.half_k.mul(norm.sub(c.e.mul(c.e))).mul(c.inv_s);
        if let Some(t) = &c.extra {
            // + x′ᵢᵀ H̄ y′ᵢ − k c ‖x′ᵢ‖² + (x′ᵢ · x̄̄ + y′ᵢ · ȳ̄) / W.
            let mut v = zero;
            for a in 0..D {
                let mut hy = t.gxc[a].sub(t.kc.mul(x[a]));
                for j in 0..D {
                    hy = hy.add(t.h[a][j].mul(y[j]));
                }
                let term = x[a].mul(hy).add(y[a].mul(t.gyc[a]));
                v = if a == 0 { term } else { v.add(term) };
            }
            gw = gw.add(v);
        }
    }
    Terms {
        x: gx,
        y: gy,
        w: gw,
    }
}

/// A block's terms into the sinks, its first `len` points from point `first` of the job's
/// `item`-th item.
#[inline(always)]
fn put<T: Real, Q: BlockMath, const D: usize>(
    [sx, sy, sw]: &mut [&mut Sink<'_, T>; 3],
    (item, n): (usize, usize),
    (first, len): (usize, usize),
    g: Terms<Q, D>,
) {
    sx.put_points((item, n), (first, len), g.x);
    sy.put_points((item, n), (first, len), g.y);
    sw.put_points((item, n), (first, len), [g.w]);
}
