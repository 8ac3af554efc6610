//! The point-to-point step: the (weighted) Kabsch fit of the pairs, and the objective.

use super::iterate::{Buffers, Problem};
use super::loss::Loss;
use super::matching::Match;
use super::options::Pose;
use super::target::{Search, Tree};
use crate::align::{align_item, AlignOptions};
use crate::decomp::Decompose;
use crate::mat::Mat;

impl<const D: usize> Problem<'_, D>
where
    Tree<D>: Search<D>,
    Mat<f64, D>: Decompose<f64, D>,
{
    /// The objective and the number of correspondences.
    pub(super) fn objective(loss: &Loss, matches: &[Match]) -> (f64, usize) {
        let (cap, cut2) = (loss.cap(), loss.cut2);
        let mut sum = 0.0;
        let mut pairs = 0;
        for m in matches {
            if m.d2 <= cut2 {
                sum += loss.rho(m.r2);
                pairs += 1;
            } else {
                sum += cap;
            }
        }
        (sum / matches.len() as f64, pairs)
    }

    /// The point-to-point step: the weighted Kabsch/Umeyama fit of the source onto its
    /// partners; `None` when the weights vanish.
    pub(super) fn point_step(
        &self,
        loss: &Loss,
        matches: &[Match],
        buf: &mut Buffers,
    ) -> Option<Pose<D>> {
        buf.s.clear();
        buf.t.clear();
        buf.w.clear();
        let weighted = loss.kernel.is_some();
        for (i, m) in matches.iter().enumerate() {
            if m.d2 > loss.cut2 {
                continue;
            }
            let w = loss.weight(m.r2);
            if w == 0.0 {
                continue;
            }
            buf.s.extend_from_slice(&self.source[i]);
            buf.t.extend_from_slice(&self.target.points[m.j as usize]);
            if weighted {
                buf.w.push(w);
            }
        }
        if buf.s.is_empty() {
            return None;
        }
        let w = weighted.then_some(&buf.w[..]);
        let opts = AlignOptions {
            scale: self.opts.scale,
            reflection: false,
        };
        let fit = align_item::<f64, D>(&buf.s, &buf.t, w, opts, 0).ok()?;
        Some(Pose {
            rotation: fit.rotation,
            translation: fit.translation,
            scale: fit.scale,
        })
    }
}
