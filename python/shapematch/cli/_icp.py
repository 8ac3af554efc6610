"""``shapematch align --icp``: registration without correspondences (``sm.icp``), for
``cli/align.py``."""

from __future__ import annotations

import numpy as np

import shapematch as sm
from shapematch.cli._common import Failure, note
from shapematch.io import PointFile


def register(
    src: PointFile,
    tgt: PointFile,
    s_fit: np.ndarray,
    t_fit: np.ndarray,
    *,
    plane: bool,
    max_distance: float | None,
    scale: bool,
    starts: int,
) -> tuple[sm.Registration, dict]:
    """ICP of the source's fit atoms ``s_fit`` onto the target's ``t_fit``; the target's
    normals come from its file where it has them (PLY ``nx ny nz``), else are estimated.
    Returns the fit and the report's entries."""
    if src.points.shape[-1] != tgt.points.shape[-1]:
        raise Failure(
            f"{src.path} is {src.points.shape[-1]}-dimensional, "
            f"{tgt.path} {tgt.points.shape[-1]}-dimensional"
        )
    normals = tgt.normals() if plane else None
    if normals is not None:
        normals = normals[t_fit]
        note("normals from the target file")
    try:
        fit = sm.icp(
            src.points[s_fit],
            tgt.points[t_fit],
            method="plane" if plane else "point",
            normals=normals,
            max_distance=max_distance,
            scale=scale,
            starts=starts,
        )
    except ValueError as e:
        raise Failure(str(e)) from None
    if fit.status != "converged":
        note(f"warning: ICP ended '{fit.status}'")
    report = {
        "fitness": float(fit.fitness),
        # NaN (no correspondences) is not JSON.
        "inlier_rmse": float(fit.inlier_rmse) if np.isfinite(fit.inlier_rmse) else None,
        "status": fit.status,
        "iterations": fit.iterations,
        "max_distance": float(fit.max_distance),
        "start": fit.start,
    }
    return fit, report
