//! The robust loss `ρ` of squared residuals, cut at `max_distance`, its weights for the
//! reweighted least squares, and whether two starts' pairs are indistinct.

use super::matching::Match;
use super::options::Kernel;

/// Standard errors of the per-point cost differences within which two starts' objectives
/// count as equally good (see [`indistinct`]).
pub(super) const AMBIGUOUS_STANDARD_ERRORS: f64 = 3.0;

/// The robust loss `ρ` of squared residuals, cut at `max_distance`.
#[derive(Clone, Copy, Debug)]
pub(super) struct Loss {
    pub(super) kernel: Option<Kernel>,
    /// `max_distance` and its square (0 where it underflows: only coincident points pair).
    pub(super) cut: f64,
    pub(super) cut2: f64,
    /// The kernel's scale squared (Huber's `k²`, Tukey's `c²`).
    pub(super) k2: f64,
}

impl Loss {
    pub(super) fn new(kernel: Option<Kernel>, max_distance: f64) -> Self {
        let k = match kernel {
            Some(Kernel::Huber) => max_distance / 3.0,
            _ => max_distance,
        };
        Loss {
            kernel,
            cut: max_distance,
            cut2: max_distance * max_distance,
            k2: k * k,
        }
    }

    /// `ρ(s)` for a squared residual `s ≤ cut2`.
    #[inline(always)]
    pub(super) fn rho(&self, s: f64) -> f64 {
        match self.kernel {
            None => s,
            Some(Kernel::Huber) if s <= self.k2 => s,
            Some(Kernel::Huber) => 2.0 * (self.k2 * s).sqrt() - self.k2,
            Some(Kernel::Tukey) => {
                let u = 1.0 - (s / self.k2).min(1.0);
                self.k2 / 3.0 * (1.0 - u * u * u)
            }
        }
    }

    /// The cost of a point without a partner.
    pub(super) fn cap(&self) -> f64 {
        self.rho(self.cut2)
    }

    /// The reweighting `ρ'(s)`.
    #[inline(always)]
    pub(super) fn weight(&self, s: f64) -> f64 {
        match self.kernel {
            None => 1.0,
            Some(Kernel::Huber) if s <= self.k2 => 1.0,
            Some(Kernel::Huber) => (self.k2 / s).sqrt(),
            Some(Kernel::Tukey) => {
                let u = 1.0 - (s / self.k2).min(1.0);
                u * u
            }
        }
    }
}

/// Whether the points cannot tell two poses apart: the mean of the per-point differences
/// of their costs (the difference of the objectives) is within [`AMBIGUOUS_STANDARD_ERRORS`]
/// standard errors of that mean. A wrong pose of a shape that nearly maps onto itself (a
/// nut's threads, a part seen in part) is a few per cent worse than the right one, well
/// within the scatter of its points' costs, so neither deserves trust.
pub(super) fn indistinct(loss: &Loss, a: &[Match], b: &[Match]) -> bool {
    let cost = |m: &Match| {
        if m.d2 <= loss.cut2 {
            loss.rho(m.r2)
        } else {
            loss.cap()
        }
    };
    let n = a.len() as f64;
    let diff = || a.iter().zip(b).map(|(x, y)| cost(y) - cost(x));
    let mean = diff().sum::<f64>() / n;
    let var = diff().map(|d| (d - mean) * (d - mean)).sum::<f64>() / (n - 1.0).max(1.0);
    mean.abs() <= AMBIGUOUS_STANDARD_ERRORS * (var / n).sqrt()
}
