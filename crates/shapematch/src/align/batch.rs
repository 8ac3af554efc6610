//! Alignment, RMSD and affine fits of every item of a batch of point-set pairs, in parallel
//! jobs; pairs go eight at a time through one lane-parallel SVD of their `H` matrices, and
//! float32 frames against one reference through the one-pass sums of the frames path (`align/frames.rs`).

pub use super::frames::{frame_align_reference, frame_fallbacks, frame_rmsd_reference};
use super::frames::{frames_rmsd, Frames, FramesGroup};
pub use super::items::PointBatch;
use super::items::{
    check_pairs, first_error, pair, set_lane, svd_lane, Batches, Pair, ALIGN_GROUP,
};
use super::sums::move_points;
use super::{affine_item, AffineAlignment, AlignOptions, Alignment};
use crate::alloc::with_capacity;
use crate::decomp::Decompose;
use crate::error::Error;
use crate::lane::Real;
use crate::mat::Mat;
use crate::simd::{dispatch, Isa, Kernel, SimdLevel};
use crate::threads::{by_jobs, group_items_per_job, items_per_job};
use rayon::prelude::*;

/// Pair up the items of `source`, `target` and `weights` (broadcasting single items), check
/// them (the coordinates only where `coordinates`: else `f` must), and run `f` on item `i`'s
/// pair, in parallel for large batches. On bad input the error of the first bad item (in
/// batch order) is returned and nothing else.
fn pairs<'a, T: Real, R: Send>(
    d: usize,
    batches: Batches<'a, T>,
    coordinates: bool,
    f: impl Fn(&[T], &[T], Option<&[T]>, usize) -> Result<R, Error> + Sync,
) -> Result<Vec<R>, Error> {
    let (source, target, weights) = batches;
    let (count, n) = check_pairs(d, source, target, weights)?;
    let run = |i: usize| -> Result<R, Error> {
        let (s, t, w) = pair(d, n, batches, i, coordinates)?;
        f(s, t, w, i)
    };
    let min_len = items_per_job(n);
    let mut out: Vec<Result<R, Error>> = with_capacity(count)?;
    if count <= min_len {
        out.extend((0..count).map(run));
    } else {
        crate::threads::install(|| {
            (0..count)
                .into_par_iter()
                .with_min_len(min_len)
                .map(run)
                .collect_into_vec(&mut out)
        })
    };
    if out.iter().any(Result::is_err) {
        return Err(first_error(d, n, batches, count));
    }
    Ok(out.into_iter().flatten().collect())
}

/// Align `pairs` (at most [`ALIGN_GROUP`]; pair `l` is item `first + l`, its weights valid)
/// into `out`: moments one pair at a time (checking the coordinates), the SVDs of all their
/// `H` at once, then the rest one pair at a time. Every lane of the SVD equals the scalar
/// one, so the results are those of [`align_item`].
#[inline(always)]
fn align_group<T: Real, const D: usize>(
    pairs: &[Pair<'_, T>],
    first: usize,
    out: &mut [Alignment<T, D>],
    opts: AlignOptions,
) -> Result<(), Error>
where
    Mat<<f64 as Real>::Wide, D>: Decompose<<f64 as Real>::Wide, D>,
    Mat<f64, D>: Decompose<f64, D>,
{
    let mut moments = [None; ALIGN_GROUP];
    let mut h = Mat::<<f64 as Real>::Wide, D>::identity();
    for (l, &(s, t, w)) in pairs.iter().enumerate() {
        let m = super::moments::<T, D>(s, t, w, first + l)?;
        set_lane(&mut h, l, &m.h);
        moments[l] = Some(m);
    }
    let svd = h.svd_rotations();
    for (l, (&(s, t, w), slot)) in pairs.iter().zip(out.iter_mut()).enumerate() {
        let one = svd_lane(&svd, l);
        let m = moments[l].as_ref().expect("moments of every pair");
        *slot = super::fit_from_moments::<T, D>(s, t, w, m, &one, opts);
    }
    Ok(())
}

/// [`align_group`] as a kernel, run at AVX2 at most (its AVX-512 copy measured slower: one
/// register per SVD value exposes the square roots' latency).
struct AlignGroup<'a, 'p, T: Real, const D: usize> {
    pairs: &'a [Pair<'p, T>],
    first: usize,
    out: &'a mut [Alignment<T, D>],
    opts: AlignOptions,
}

impl<T: Real, const D: usize> Kernel for AlignGroup<'_, '_, T, D>
where
    Mat<<f64 as Real>::Wide, D>: Decompose<<f64 as Real>::Wide, D>,
    Mat<f64, D>: Decompose<f64, D>,
{
    type Output = Result<(), Error>;
    const WIDEST: SimdLevel = SimdLevel::Avx2;

    #[inline(always)]
    fn run<S: Isa>(self) -> Self::Output {
        align_group::<T, D>(self.pairs, self.first, self.out, self.opts)
    }
}

/// [`crate::align::align`] for every item of a batch.
pub fn align<T: Real, const D: usize>(
    source: PointBatch<'_, T>,
    target: PointBatch<'_, T>,
    weights: Option<PointBatch<'_, T>>,
    opts: AlignOptions,
) -> Result<Vec<Alignment<T, D>>, Error>
where
    Mat<<f64 as Real>::Wide, D>: Decompose<<f64 as Real>::Wide, D>,
    Mat<f64, D>: Decompose<f64, D>,
{
    let batches = (source, target, weights);
    let (count, n) = check_pairs(D, source, target, weights)?;
    let mut out: Vec<Alignment<T, D>> = with_capacity(count)?;
    out.resize(count, Alignment::unset());
    let frames = Frames::<T, D>::of(batches, count)?;
    let run = |first: usize, chunk: &mut [Alignment<T, D>]| -> Result<(), Error> {
        for (g, slots) in chunk.chunks_mut(ALIGN_GROUP).enumerate() {
            align_slots(
                frames.as_ref().map(|(f, x)| (f, *x)),
                batches,
                n,
                first + g * ALIGN_GROUP,
                slots,
                opts,
            )?;
        }
        Ok(())
    };
    by_jobs(&mut out, n, ALIGN_GROUP, run).map_err(|_| first_error(D, n, batches, count))?;
    Ok(out)
}

/// Where [`align_into`] writes each item's alignment: `rotation` (`D·D` values an item,
/// row-major), `translation` (`D`), `scale`, `rmsd` and `rank` (one each, the rank as
/// NumPy's default integer).
pub struct AlignmentColumns<'a, T> {
    /// `R` of every item.
    pub rotation: &'a mut [T],
    /// `t` of every item.
    pub translation: &'a mut [T],
    /// `c` of every item.
    pub scale: &'a mut [T],
    /// The RMSD of every item.
    pub rmsd: &'a mut [T],
    /// The rank of every item's `H`.
    pub rank: &'a mut [i64],
}

impl<'a, T: Real> AlignmentColumns<'a, T> {
    /// The columns checked against `count` items of dimension `d`.
    fn check(&self, count: usize, d: usize) -> Result<(), Error> {
        for (buffer, got, per) in [
            ("rotation", self.rotation.len(), d * d),
            ("translation", self.translation.len(), d),
            ("scale", self.scale.len(), 1),
            ("rmsd", self.rmsd.len(), 1),
            ("rank", self.rank.len(), 1),
        ] {
            if got != count * per {
                return Err(Error::BufferLength {
                    buffer: buffer.into(),
                    expected: count * per,
                    got,
                });
            }
        }
        Ok(())
    }

    /// The columns of items `0 .. per_job`, `per_job .. 2 per_job`, … (the jobs' parts).
    fn jobs(self, per_job: usize, d: usize) -> Vec<AlignmentColumns<'a, T>> {
        let AlignmentColumns {
            rotation,
            translation,
            scale,
            rmsd,
            rank,
        } = self;
        (rotation.chunks_mut(per_job * d * d))
            .zip(translation.chunks_mut(per_job * d))
            .zip(scale.chunks_mut(per_job))
            .zip(rmsd.chunks_mut(per_job))
            .zip(rank.chunks_mut(per_job))
            .map(
                |((((rotation, translation), scale), rmsd), rank)| AlignmentColumns {
                    rotation,
                    translation,
                    scale,
                    rmsd,
                    rank,
                },
            )
            .collect()
    }

    /// Item `k`'s entries set to `a`.
    fn set<const D: usize>(&mut self, k: usize, a: &Alignment<T, D>) {
        self.rotation[k * D * D..][..D * D].copy_from_slice(a.rotation.0.as_flattened());
        self.translation[k * D..][..D].copy_from_slice(&a.translation.0);
        (self.scale[k], self.rmsd[k], self.rank[k]) = (a.scale, a.rmsd, i64::from(a.rank));
    }

    /// `fit(g, slots)` for each group of items `g ..` of these columns, each item then
    /// written and passed to `then` (with the columns, to read back).
    fn fill<const D: usize>(
        &mut self,
        mut fit: impl FnMut(usize, &mut [Alignment<T, D>]) -> Result<(), Error>,
        mut then: impl FnMut(&Self, usize),
    ) -> Result<(), Error> {
        for g in (0..self.scale.len()).step_by(ALIGN_GROUP) {
            let mut slots = [Alignment::unset(); ALIGN_GROUP];
            let slots = &mut slots[..ALIGN_GROUP.min(self.scale.len() - g)];
            fit(g, slots)?;
            for (l, a) in slots.iter().enumerate() {
                self.set(g + l, a);
                then(self, g + l);
            }
        }
        Ok(())
    }

    /// Item `k`'s points `src` (or `dst` itself) moved by its alignment into `dst`, as
    /// [`Alignment::apply`] moves them: by `c R` rounded to `T`, then `t`, in f64.
    fn move_item<const D: usize>(&self, k: usize, src: Option<&[T]>, dst: &mut [T]) {
        let c = self.scale[k];
        let r = &self.rotation[k * D * D..][..D * D];
        let m: [[f64; D]; D] =
            core::array::from_fn(|a| core::array::from_fn(|b| (r[a * D + b] * c).to_f64()));
        let t: [f64; D] = core::array::from_fn(|a| self.translation[k * D + a].to_f64());
        move_points::<T, D>(src, dst, &m, &t);
    }
}

/// [`align`] into columns rather than a `Vec` of [`Alignment`]s: each job aligns its groups
/// and writes their values straight into its part of each column (one write of the results,
/// no array of them to split afterwards).
///
/// # Errors
/// Those of [`align`], and [`Error::BufferLength`] when a column does not hold one entry
/// per item; on an error the columns' values are unspecified.
pub fn align_into<T: Real, const D: usize>(
    source: PointBatch<'_, T>,
    target: PointBatch<'_, T>,
    weights: Option<PointBatch<'_, T>>,
    opts: AlignOptions,
    out: AlignmentColumns<'_, T>,
) -> Result<(), Error>
where
    Mat<<f64 as Real>::Wide, D>: Decompose<<f64 as Real>::Wide, D>,
    Mat<f64, D>: Decompose<f64, D>,
{
    let batches = (source, target, weights);
    let (count, n) = check_pairs(D, source, target, weights)?;
    out.check(count, D)?;
    let frames = Frames::<T, D>::of(batches, count)?;
    let job = |first: usize, mut cols: AlignmentColumns<'_, T>| {
        let fit = |g: usize, slots: &mut [Alignment<T, D>]| {
            let frames = frames.as_ref().map(|(f, x)| (f, *x));
            align_slots(frames, batches, n, first + g, slots, opts)
        };
        cols.fill(fit, |_, _| ())
    };
    let per_job = group_items_per_job(n, ALIGN_GROUP);
    let done = if count <= per_job {
        job(0, out)
    } else {
        crate::threads::install(|| {
            (out.jobs(per_job, D).into_par_iter().enumerate())
                .try_for_each(|(j, cols)| job(j * per_job, cols))
        })
    };
    done.map_err(|_| first_error(D, n, batches, count))
}

/// Every frame moved onto `reference` by its rigid (or similarity) fit, the fits written
/// into `out` as by [`align_into`] (the frames the source, `reference` the target): the
/// frames of `src` written into `dst`, or `dst`'s own frames moved in place where `src` is
/// `None`. Float32 frames of `src` against one reference are fitted a group of eight at a
/// time and moved while they are in cache (one read of `src` and one write of `dst` in
/// all). Frames moved in place are all fitted first ([`align_into`]) and moved afterwards,
/// so that no frame is written before every fit is known and a bad frame leaves them as
/// they were (a check of every value first costs as much as the second read it saves).
///
/// # Errors
/// Those of [`align_into`]; [`Error::BufferLength`] when `dst` does not hold whole frames of
/// `reference`'s points or `src` differs from it in length. On an error frames moved in
/// place are unchanged; otherwise `dst` and the columns are unspecified.
pub fn superpose_into<T: Real, const D: usize>(
    src: Option<&[T]>,
    dst: &mut [T],
    reference: &[T],
    weights: Option<PointBatch<'_, T>>,
    opts: AlignOptions,
    out: AlignmentColumns<'_, T>,
) -> Result<(), Error>
where
    Mat<<f64 as Real>::Wide, D>: Decompose<<f64 as Real>::Wide, D>,
    Mat<f64, D>: Decompose<f64, D>,
{
    let per = reference.len();
    let count = dst.len().checked_div(per).unwrap_or(0);
    let lengths = [
        ("coordinates", dst.len()),
        ("source", src.map_or(dst.len(), <[T]>::len)),
    ];
    if let Some(&(buffer, got)) = lengths.iter().find(|(_, got)| *got != count * per) {
        return Err(Error::BufferLength {
            buffer: buffer.into(),
            expected: count * per,
            got,
        });
    }
    let n = per / D;
    let per_job = group_items_per_job(n, ALIGN_GROUP);
    let target = PointBatch {
        data: reference,
        items: 1,
    };
    let fused = match src {
        Some(data) => {
            let source = PointBatch { data, items: count };
            check_pairs(D, source, target, weights)?;
            out.check(count, D)?;
            (Frames::<T, D>::apply((source, target, weights), count))
                .then(|| Frames::<T, D>::against(reference, weights.map(|w| w.data), true))
                .transpose()?
                .map(|f| (f, data))
        }
        None => None,
    };
    let Some((f, src)) = fused else {
        // Aligned first, then moved: no frame is written before every fit is known.
        let source = PointBatch {
            data: src.unwrap_or(dst),
            items: count,
        };
        let cols = AlignmentColumns {
            rotation: &mut *out.rotation,
            translation: &mut *out.translation,
            scale: &mut *out.scale,
            rmsd: &mut *out.rmsd,
            rank: &mut *out.rank,
        };
        align_into::<T, D>(source, target, weights, opts, cols)?;
        let work =
            |(k, x): (usize, &mut [T])| out.move_item::<D>(k, src.map(|s| &s[k * per..][..per]), x);
        if count <= items_per_job(n) {
            dst.chunks_mut(per).enumerate().for_each(work);
        } else {
            crate::threads::install(|| {
                (dst.par_chunks_mut(per).enumerate())
                    .with_min_len(items_per_job(n))
                    .for_each(work)
            });
        }
        return Ok(());
    };
    let job = |first: usize, mut cols: AlignmentColumns<'_, T>, x: &mut [T]| {
        let src = &src[first * per..][..x.len()];
        let fit = |g: usize, slots: &mut [Alignment<T, D>]| {
            dispatch(FramesGroup {
                f: &f,
                group: &src[g * per..][..slots.len() * per],
                first: first + g,
                out: slots,
                opts,
            })
        };
        let moved = |cols: &AlignmentColumns<'_, T>, k: usize| {
            let one = k * per..(k + 1) * per;
            cols.move_item::<D>(k, Some(&src[one.clone()]), &mut x[one]);
        };
        cols.fill(fit, moved)
    };
    let done = if count <= per_job {
        job(0, out, dst)
    } else {
        crate::threads::install(|| {
            (out.jobs(per_job, D).into_par_iter())
                .zip(dst.par_chunks_mut(per_job * per))
                .enumerate()
                .try_for_each(|(j, (cols, x))| job(j * per_job, cols, x))
        })
    };
    let source = PointBatch {
        data: src,
        items: count,
    };
    done.map_err(|_| first_error(D, n, (source, target, weights), count))
}

/// Items `first ..` of a batch aligned into `slots` (one group at most): the frames' kernel
/// where the batch is frames against one reference, else the pairs' groups.
#[inline(always)]
fn align_slots<T: Real, const D: usize>(
    frames: Option<(&Frames<'_, T, D>, &[T])>,
    batches: Batches<'_, T>,
    n: usize,
    first: usize,
    slots: &mut [Alignment<T, D>],
    opts: AlignOptions,
) -> Result<(), Error>
where
    Mat<<f64 as Real>::Wide, D>: Decompose<<f64 as Real>::Wide, D>,
    Mat<f64, D>: Decompose<f64, D>,
{
    if let Some((f, x)) = frames {
        return dispatch(FramesGroup {
            f,
            group: &x[first * n * D..][..slots.len() * n * D],
            first,
            out: slots,
            opts,
        });
    }
    let mut group = [(&[][..], &[][..], None); ALIGN_GROUP];
    for (k, p) in group.iter_mut().take(slots.len()).enumerate() {
        *p = pair(D, n, batches, first + k, false)?;
    }
    dispatch(AlignGroup {
        pairs: &group[..slots.len()],
        first,
        out: slots,
        opts,
    })
}

/// The RMSD of every item: after optimal rigid superposition when `superpose`, otherwise
/// of the coordinates as given.
pub fn rmsd<T: Real, const D: usize>(
    source: PointBatch<'_, T>,
    target: PointBatch<'_, T>,
    weights: Option<PointBatch<'_, T>>,
    superpose: bool,
) -> Result<Vec<T>, Error>
where
    Mat<<f64 as Real>::Wide, D>: Decompose<<f64 as Real>::Wide, D>,
    Mat<f64, D>: Decompose<f64, D>,
{
    if superpose {
        let batches = (source, target, weights);
        let (count, n) = check_pairs(D, source, target, weights)?;
        if let Some((f, frames)) = Frames::<T, D>::of(batches, count)? {
            return frames_rmsd::<T, D>(&f, frames, batches, count, n);
        }
        // The pairs go through the alignment's groups of eight (one lane-parallel SVD for
        // all), which is faster than one pair at a time.
        let fits = align::<T, D>(source, target, weights, AlignOptions::default())?;
        let mut out = with_capacity(fits.len())?;
        out.extend(fits.iter().map(|f| f.rmsd));
        return Ok(out);
    }
    pairs(D, (source, target, weights), true, |s, t, w, _| {
        Ok(super::plain_rmsd::<T, D>(s, t, w))
    })
}

/// [`crate::align::align_affine`] for every item of a batch.
pub fn align_affine<T: Real, const D: usize>(
    source: PointBatch<'_, T>,
    target: PointBatch<'_, T>,
    weights: Option<PointBatch<'_, T>>,
) -> Result<Vec<AffineAlignment<T, D>>, Error>
where
    Mat<f64, D>: Decompose<f64, D>,
{
    pairs(D, (source, target, weights), true, |s, t, w, _| {
        Ok(affine_item::<T, D>(s, t, w))
    })
}

/// `x ↦ M x + t` for every point of every item: `dst` holds `items·n·D` coordinates (moved in
/// place, or written from `src` of the same length), `linear` the `D×D` matrices `M`
/// (row-major) and `translation` the `t`, one per item or one for all. Computed in f64 and
/// rounded once: one read and one write of the coordinates, in parallel for large batches.
///
/// # Errors
/// [`Error::BufferLength`] when the buffers do not match `n` and each other.
pub fn transform<T: Real, const D: usize>(
    src: Option<&[T]>,
    dst: &mut [T],
    n: usize,
    linear: &[T],
    translation: &[T],
) -> Result<(), Error> {
    let per = n * D;
    let items = dst.len().checked_div(per).unwrap_or(0);
    let length = |buffer: &str, got: usize, one: usize| {
        if got == one || got == items * one {
            Ok(())
        } else {
            Err(Error::BufferLength {
                buffer: buffer.into(),
                expected: items * one,
                got,
            })
        }
    };
    length("coordinates", dst.len(), per)?;
    if let Some(src) = src {
        length("source", src.len(), dst.len())?;
    }
    length("linear", linear.len(), D * D)?;
    length("translation", translation.len(), D)?;
    if per == 0 || items == 0 {
        return Ok(());
    }
    let work = |(i, out): (usize, &mut [T])| {
        let k = if linear.len() == D * D { 0 } else { i };
        let j = if translation.len() == D { 0 } else { i };
        let m: [[f64; D]; D] = core::array::from_fn(|a| {
            core::array::from_fn(|c| linear[(k * D + a) * D + c].to_f64())
        });
        let t: [f64; D] = core::array::from_fn(|a| translation[j * D + a].to_f64());
        move_points::<T, D>(src.map(|s| &s[i * per..][..per]), out, &m, &t);
    };
    let min_len = items_per_job(n);
    if items <= min_len {
        dst.chunks_mut(per).enumerate().for_each(work);
    } else {
        crate::threads::install(|| {
            dst.par_chunks_mut(per)
                .enumerate()
                .with_min_len(min_len)
                .for_each(work)
        });
    }
    Ok(())
}
