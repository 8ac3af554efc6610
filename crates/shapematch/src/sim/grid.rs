//! Overlapping grid clusters, as the paper makes them.

use super::error::SimError;
use crate::alloc::{filled, reserve, with_capacity};

/// Overlapping grid clusters as in the paper: for every occupied cell of a grid of spacing
/// `cell`, the particles of the 2×2(×2) block of cells starting there. Clusters with fewer
/// than `D + 1` particles are dropped unless that leaves a particle in no cluster.
///
/// # Errors
/// [`SimError::OutOfMemory`] where the clusters cannot be allocated.
pub fn grid_clusters<const D: usize>(
    positions: &[[f64; D]],
    cell: f64,
) -> Result<Vec<Vec<usize>>, SimError> {
    let n = positions.len();
    let key = |p: &[f64; D]| -> [i64; D] { core::array::from_fn(|k| (p[k] / cell).floor() as i64) };
    let mut keys = with_capacity(n)?;
    keys.extend(positions.iter().map(key));
    // The particles sorted by cell, in index order within one: each cell is a run of them.
    let mut order = with_capacity(n)?;
    order.extend(0..n);
    order.sort_unstable_by_key(|&i| (keys[i], i));
    let mut cells: Vec<([i64; D], usize)> = Vec::new(); // (cell, where its run starts)
    for (at, &i) in order.iter().enumerate() {
        if cells.last().is_none_or(|c| c.0 != keys[i]) {
            reserve(&mut cells, 1)?;
            cells.push((keys[i], at));
        }
    }
    let run = |c: usize| {
        let end = cells.get(c + 1).map_or(n, |next| next.1);
        &order[cells[c].1..end]
    };
    let mut out: Vec<Vec<usize>> = Vec::new();
    let mut covered = filled(false, n)?;
    for &(base, _) in &cells {
        let mut members = Vec::new();
        for c in 0..(1usize << D) {
            let k: [i64; D] = core::array::from_fn(|d| base[d] + ((c >> d) & 1) as i64);
            if let Ok(at) = cells.binary_search_by(|probe| probe.0.cmp(&k)) {
                let list = run(at);
                reserve(&mut members, list.len())?;
                members.extend_from_slice(list);
            }
        }
        members.sort_unstable();
        if members.len() > D {
            for &i in &members {
                covered[i] = true;
            }
            reserve(&mut out, 1)?;
            out.push(members);
        }
    }
    // Particles of sparse regions join one cluster of all the uncovered ones.
    let uncovered = covered.iter().filter(|&&c| !c).count();
    if uncovered > 0 {
        let mut rest = with_capacity(uncovered)?;
        rest.extend((0..n).filter(|&i| !covered[i]));
        reserve(&mut out, 1)?;
        out.push(rest);
    }
    Ok(out)
}
