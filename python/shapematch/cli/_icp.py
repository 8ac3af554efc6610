"""``shapematch align --icp``: registration without correspondences (``sm.icp``), for
``cli/align.py``."""

from __future__ import annotations

import numpy as np

import shapematch as sm
from shapematch.cli._common import Failure, note, progress_bar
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
    Returns the fit and the report's entries. Many starts show a progress bar; Ctrl-C and
    SIGTERM stop the registration between updates."""
    if scale and plane:
        raise Failure("--scale needs point-to-point ICP: drop --plane or --scale")
    if src.points.shape[-1] != tgt.points.shape[-1]:
        raise Failure(
            f"{src.path} is {src.points.shape[-1]}-dimensional, "
            f"{tgt.path} {tgt.points.shape[-1]}-dimensional"
        )
    normals = tgt.normals() if plane else None
    if normals is not None:
        normals = normals[t_fit]
        note("normals from the target file")
    with progress_bar(starts, "ICP starts", minimum=100) as bar:
        try:
            fit = sm.icp(
                src.points[s_fit],
                tgt.points[t_fit],
                method="plane" if plane else "point",
                normals=normals,
                max_distance=max_distance,
                scale=scale,
                starts=starts,
                progress=bar.advance,
            )
        except ValueError as e:
            raise Failure(_in_cli_terms(str(e))) from None
        except MemoryError:
            raise Failure(f"--starts {starts}: not enough memory for so many starts") from None
    if fit.status != "converged":
        note(f"warning: ICP ended '{fit.status}'")
    report = {
        "fitness": float(fit.fitness),
        # NaN (no correspondences) is not JSON.
        "inlier_rmse": float(fit.inlier_rmse) if np.isfinite(fit.inlier_rmse) else None,
        "status": fit.status,
        "iterations": fit.iterations,
        "coarse_iterations": fit.coarse_iterations,
        "max_distance": float(fit.max_distance),
        "start": fit.start,
    }
    return fit, report


def _in_cli_terms(message: str) -> str:
    """``sm.icp``'s message with its parameters named as the command's options."""
    for name, option in (("max_distance", "--max-distance"), ("starts", "--starts")):
        message = message.replace(name, option)
    return message
