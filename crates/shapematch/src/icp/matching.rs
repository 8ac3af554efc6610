//! Correspondence search: each source point's nearest target point within the cut, in
//! parallel chunks, each search bounded by the partner under the previous pose or the
//! point before's.

use super::cells::Cells;
use super::iterate::Problem;
use super::options::{Method, Pose};
use super::target::{Search, Target, Tree, CHUNK, SLACK};
use crate::decomp::Decompose;
use crate::mat::{Mat, Vector};
use rayon::prelude::*;

/// A source point's nearest target point: its index, squared distance, and the squared
/// residual the objective takes (the distance, or the distance to the tangent plane).
#[derive(Clone, Copy, Debug, Default)]
pub(super) struct Match {
    pub(super) j: u32,
    pub(super) d2: f64,
    pub(super) r2: f64,
}

/// The nearest target point of `y` within `√cut2` and its squared distance. `near` are
/// target points likely near it (the point's partner under a nearby pose, the partner just
/// found for the source point before it in spatial order): the nearest is no farther than
/// either, so where one is within the cut the search skips every cell beyond it. Otherwise
/// the grid of occupied cells may prove that there is no partner before the search bounded
/// by the cut. Where the bound is more than half a grid cell, the search goes through the
/// grid's tight boxes rather than the k-d tree (see [`Cells`]); `scratch` is its buffer.
#[inline(always)]
pub(super) fn nearest<const D: usize>(
    tgt: &Target<D>,
    cells: Option<&Cells<D>>,
    y: &Vector<f64, D>,
    near: [Option<u32>; 2],
    cut2: f64,
    scratch: &mut Vec<(f64, u32)>,
) -> Option<(u32, f64)>
where
    Tree<D>: Search<D>,
{
    let d2 = |j: u32| (*y - Vector(tgt.points[j as usize])).norm_squared();
    let bound = near
        .into_iter()
        .flatten()
        .map(d2)
        .fold(f64::INFINITY, f64::min)
        * (1.0 + SLACK);
    if bound >= cut2 && cells.is_some_and(|c| c.clear(&y.0, cut2)) {
        return None;
    }
    let bound = bound.min(cut2);
    match cells {
        Some(c) if bound > c.far2 => c.nearest_within(&tgt.points, &y.0, bound, scratch),
        _ => {
            let (_, j) = tgt.tree.nearest_within(&y.0, bound)?;
            Some((j, d2(j)))
        }
    }
}

impl<const D: usize> Problem<'_, D>
where
    Tree<D>: Search<D>,
    Mat<f64, D>: Decompose<f64, D>,
{
    /// Every source point's nearest target point under `pose` within `√cut2`, in parallel;
    /// an infinite distance for none (farther partners are no correspondences, and the
    /// bounded search skips the far cells, where most of the time goes when few points are
    /// within the cut). The partners under a nearby pose (`hint`) narrow each search further
    /// without changing its result.
    pub(super) fn correspond(
        &self,
        pose: &Pose<D>,
        cut2: f64,
        hint: Option<&[Match]>,
        out: &mut [Match],
    ) {
        let (src, tgt, cells) = (self.source, self.target, self.cells.as_ref());
        let normals = match self.opts.method {
            Method::Plane => tgt.normals.as_deref(),
            Method::Point => None,
        };
        let job = |(c, slots): (usize, &mut [Match])| {
            // The partner of the chunk's previous point: where the pose has moved far, often
            // nearer than the point's own old partner (and known within the chunk alone, so
            // nothing depends on how chunks are spread over threads).
            let mut last = None;
            let mut scratch = Vec::new();
            for (l, m) in slots.iter_mut().enumerate() {
                let i = c * CHUNK + l;
                let y = pose.apply(&src[i]);
                let old = hint.map(|h| h[i]).filter(|o| o.d2.is_finite());
                let found = nearest(tgt, cells, &y, [old.map(|o| o.j), last], cut2, &mut scratch);
                *m = match found {
                    Some((j, d2)) if d2 <= cut2 => {
                        last = Some(j);
                        let r2 = match normals {
                            Some(nv) => {
                                let r = (y - Vector(tgt.points[j as usize])).dot(nv[j as usize]);
                                r * r
                            }
                            None => d2,
                        };
                        Match { j, d2, r2 }
                    }
                    _ => Match {
                        j: 0,
                        d2: f64::INFINITY,
                        r2: f64::INFINITY,
                    },
                };
            }
        };
        if out.len() <= CHUNK {
            job((0, out));
        } else {
            crate::threads::install(|| out.par_chunks_mut(CHUNK).enumerate().for_each(job));
        }
    }
}
