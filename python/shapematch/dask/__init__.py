"""shapematch on Dask arrays: batches bigger than memory, or than one machine.

``align``, ``rmsd``, ``svd`` and ``polar`` take ``dask.array`` inputs chunked along the batch
axis — frames ``(B, n, d)`` against a reference ``(n, d)``, or the reverse, or two
``(B, n, d)`` arrays — and return lazy dask arrays of the same shapes and dtypes as the NumPy
API. Each chunk is one task that runs the compiled batch kernel (which releases the GIL, so
the threaded scheduler uses every core); nothing loops over items in Python.
:func:`rmsd_matrix` writes the all-vs-all RMSD matrix of a trajectory to a Zarr store, one
task per block. Needs the extra ``shapematch[dask]``.

Reading big inputs lazily: :func:`from_npy` (memory-mapped), :func:`from_zarr`,
:func:`from_hdf5`. For MDAnalysis or mdtraj trajectories, write the coordinates once to Zarr
(``zarr.open(path, mode="w", shape=(frames, atoms, 3), chunks=(10_000, atoms, 3))`` filled
frame block by frame block from ``universe.trajectory`` or ``mdtraj.iterload``) and read that
with :func:`from_zarr`; see the README.

Examples
--------
>>> import numpy as np, dask.array as da, shapematch.dask as smd
>>> ref = np.random.default_rng(0).standard_normal((20, 3))
>>> frames = da.from_array(np.stack([ref + i for i in range(10)]), chunks=(4, 20, 3))
>>> r = smd.rmsd(frames, ref)
>>> r.shape, r.chunks
((10,), ((4, 4, 2),))
>>> bool(r.compute().max() < 1e-12)
True
"""

from __future__ import annotations

from shapematch.dask._batches import AlignmentArrays, align, polar, rmsd, svd
from shapematch.dask._matrix import rmsd_matrix
from shapematch.dask._sources import from_hdf5, from_npy, from_zarr

__all__ = [
    "AlignmentArrays",
    "align",
    "from_hdf5",
    "from_npy",
    "from_zarr",
    "polar",
    "rmsd",
    "rmsd_matrix",
    "svd",
]
