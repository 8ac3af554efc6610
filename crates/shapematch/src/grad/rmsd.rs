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

use crate::alloc::filled;
use crate::lane::Real;
use crate::simd::{dispatch, Isa, Kernel};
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

    /// `len` points' values, `value(a, j)` for axis `a < width` of point `j`, into the sink
    /// from point `first` of the item at `item` within the job (for a per-item sink; a
    /// shared one adds at `first` of its sum). One match per block of points.
    #[inline(always)]
    fn put(
        &mut self,
        (item, n): (usize, usize),
        (first, len, width): (usize, usize, usize),
        value: impl Fn(usize, usize) -> f64,
    ) {
        let fill = |out: &mut [T]| {
            for (j, p) in out.chunks_exact_mut(width).enumerate() {
                for (a, o) in p.iter_mut().enumerate() {
                    *o = T::splat(value(a, j));
                }
            }
        };
        match self {
            Sink::Skip => {}
            Sink::Write(out) => fill(&mut out[(item * n + first) * width..][..len * width]),
            Sink::Add(sum) => {
                for (j, p) in sum[first * width..][..len * width]
                    .chunks_exact_mut(width)
                    .enumerate()
                {
                    for (a, o) in p.iter_mut().enumerate() {
                        *o += value(a, j);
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
        let Inputs {
            source,
            target,
            weights,
            fits,
            shared,
            n,
        } = *self.inputs;
        let job = self.job;
        let lens = [n * D, n * D, n];
        let shared_yc = (shared[1] && (weights.is_none() || shared[2])).then(|| {
            let ws = weights.map(|w| &w[..n]);
            let total = ws.map_or(n as f64, |w| w.iter().map(|v| v.to_f64()).sum());
            centroid::<T, D>(&target[..n * D], ws, total)
        });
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
            let total = ws.map_or(n as f64, |w| w.iter().map(|v| v.to_f64()).sum());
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
            // A reference shared by the batch (with its weights) has one centroid.
            let yc = match shared_yc {
                Some(c) => c,
                None => centroid::<T, D>(ys, ws, total),
            };
            let [sx, sy, sw] = &mut job.sinks;
            let fit = (&m, (&xc, &yc), extra.as_ref());
            point_terms::<T, D>(xs, ys, ws, fit, (k, e * s, s), (i, [sx, sy, sw]));
        }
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

/// Points per block of [`point_terms`]: the coordinates are taken apart into one array per
/// axis, so that each formula runs over the block in lanes.
const BLOCK: usize = 32;

/// One item's terms, with ρ = (y′ − M x′) s and `e` e s (in units of [`unit_of`]): k w ρ,
/// −k w Mᵀρ and k (‖ρ‖² − e²) / 2s into the target's, source's and weights' sinks, block by
/// block, for the job's `item`-th item.
#[inline(always)]
fn point_terms<T: Real, const D: usize>(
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
    let (want_x, want_w) = (sx.wanted(), sw.wanted());
    let mut start = 0;
    while start < n {
        let len = BLOCK.min(n - start);
        let (xb, yb) = (&xs[start * D..][..len * D], &ys[start * D..][..len * D]);
        let mut x = [[0.0f64; BLOCK]; D];
        let mut y = [[0.0f64; BLOCK]; D];
        for (j, (p, q)) in xb.chunks_exact(D).zip(yb.chunks_exact(D)).enumerate() {
            for a in 0..D {
                x[a][j] = xc.centre(a, p[a].to_f64());
                y[a][j] = yc.centre(a, q[a].to_f64());
            }
        }
        let mut kw = [k; BLOCK];
        let mut wj = [1.0f64; BLOCK];
        if let Some(w) = ws {
            for ((slot, wv), v) in kw.iter_mut().zip(&mut wj).zip(&w[start..start + len]) {
                *wv = v.to_f64();
                *slot = k * *wv;
            }
        }
        // The centred points kept for the alignment's own terms (ρ takes y′'s place).
        let centred = extra.map(|e| (e, x, y));
        // ρ = y′ − M x′, in y′'s place.
        for a in 0..D {
            for j in 0..BLOCK {
                let mut v = 0.0;
                for c in 0..D {
                    v += m[a][c] * x[c][j];
                }
                y[a][j] = (y[a][j] - v) * s;
            }
        }
        let rho = y;
        let block = (start, len, D);
        if let Some((e, xp, _)) = &centred {
            // + wᵢ (H̄ᵀ x′ᵢ + ȳ̄ / W), on top of the RMSD's term.
            let mut g = [[0.0f64; BLOCK]; D];
            for a in 0..D {
                for j in 0..BLOCK {
                    let mut v = e.gyc[a];
                    for c in 0..D {
                        v += e.h[c][a] * xp[c][j];
                    }
                    g[a][j] = kw[j] * rho[a][j] + wj[j] * v;
                }
            }
            sy.put((item, n), block, |a, j| g[a][j]);
        } else {
            sy.put((item, n), block, |a, j| kw[j] * rho[a][j]);
        }
        if want_x {
            // −k w Mᵀρ, in x's place.
            for a in 0..D {
                for j in 0..BLOCK {
                    let mut back = 0.0;
                    for c in 0..D {
                        back += m[c][a] * rho[c][j];
                    }
                    x[a][j] = -kw[j] * back;
                }
            }
            if let Some((e, xp, yp)) = &centred {
                // + wᵢ (H̄ y′ᵢ − 2 k c x′ᵢ + x̄̄ / W).
                for a in 0..D {
                    for j in 0..BLOCK {
                        let mut v = e.gxc[a] - 2.0 * e.kc * xp[a][j];
                        for c in 0..D {
                            v += e.h[a][c] * yp[c][j];
                        }
                        x[a][j] += wj[j] * v;
                    }
                }
            }
            sx.put((item, n), block, |a, j| x[a][j]);
        }
        if want_w {
            let mut g = [0.0f64; BLOCK];
            for (j, slot) in g.iter_mut().enumerate() {
                let mut norm = 0.0;
                for r in &rho {
                    norm += r[j] * r[j];
                }
                *slot = 0.5 * k * (norm - e * e) / s;
                if let Some((e, xp, yp)) = &centred {
                    // + x′ᵢᵀ H̄ y′ᵢ − k c ‖x′ᵢ‖² + (x′ᵢ · x̄̄ + y′ᵢ · ȳ̄) / W.
                    let mut v = 0.0;
                    for a in 0..D {
                        let mut hy = e.gxc[a] - e.kc * xp[a][j];
                        for c in 0..D {
                            hy += e.h[a][c] * yp[c][j];
                        }
                        v += xp[a][j] * hy + yp[a][j] * e.gyc[a];
                    }
                    *slot += v;
                }
            }
            sw.put((item, n), (start, len, 1), |_, j| g[j]);
        }
        start += len;
    }
}
