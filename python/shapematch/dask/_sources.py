"""Big inputs as lazy dask arrays: ``.npy`` files memory-mapped, Zarr arrays, HDF5
datasets."""

from __future__ import annotations

import os
from typing import Any

import numpy as np

try:
    import dask.array as da
    import dask.base
except ImportError:  # pragma: no cover - exercised only without the extra
    raise ImportError("shapematch.dask needs dask: pip install 'shapematch[dask]'") from None


def local_path(path: str) -> str:
    """A local path resolved (symlinks followed, also of its missing tail's parents)."""
    return os.path.realpath(os.path.abspath(os.path.expanduser(path)))


def check_chunk(chunk: int) -> None:
    if not isinstance(chunk, (int, np.integer)) or chunk < 1:
        raise ValueError(f"chunk must be a positive number of items, got {chunk!r}")


class Npy:
    """A ``.npy`` file read slice by slice through a memory map opened per slice. Not the
    memory map itself: ``da.from_array`` copies any array with a ``copy`` method (a memory
    map into memory), and a memory map pickles its whole data to each distributed worker."""

    def __init__(self, path: str) -> None:
        mm = np.load(path, mmap_mode="r")
        self.path, self.shape, self.dtype = local_path(path), mm.shape, mm.dtype
        self.ndim = mm.ndim

    def __getitem__(self, index: Any) -> np.ndarray:
        return np.array(np.load(self.path, mmap_mode="r")[index])


def from_npy(path: str, *, chunk: int = 10_000) -> Any:
    """A ``.npy`` file, memory-mapped, as a dask array chunked by ``chunk`` items: each task
    reads its own chunk from the file.

    Parameters
    ----------
    path : str or os.PathLike
        The file.
    chunk : int
        Items per chunk along the first axis, at least 1.

    Returns
    -------
    dask array
        Lazy, in the file's shape and dtype.

    Examples
    --------
    >>> import pathlib, tempfile
    >>> import numpy as np, shapematch.dask as smd
    >>> path = pathlib.Path(tempfile.mkdtemp()) / "frames.npy"
    >>> np.save(path, np.zeros((10, 4, 3)))
    >>> smd.from_npy(str(path), chunk=4).chunks[0]
    (4, 4, 2)
    """
    check_chunk(chunk)
    npy = Npy(path)
    st = os.stat(npy.path)
    name = "from-npy-" + dask.base.tokenize(npy.path, st.st_mtime_ns, st.st_size, chunk)
    return da.from_array(npy, chunks=(chunk, *npy.shape[1:]), name=name)


def from_zarr(path: str, component: str | None = None) -> Any:
    """A Zarr array (a store path, optionally a component inside it), lazily, with its own
    chunking.

    Parameters
    ----------
    path : str or os.PathLike
        The store.
    component : str, optional
        The array inside it.

    Returns
    -------
    dask array
        Lazy, chunked as the store.

    Examples
    --------
    >>> import pathlib, tempfile
    >>> import numpy as np, zarr, shapematch.dask as smd
    >>> path = str(pathlib.Path(tempfile.mkdtemp()) / "frames.zarr")
    >>> zarr.create_array(path, shape=(6, 4, 3), chunks=(3, 4, 3), dtype="f4")[:] = 1.0
    >>> smd.from_zarr(path).chunks[0]
    (3, 3)
    """
    return da.from_zarr(path, component=component)


def from_hdf5(path: str, dataset: str, *, chunk: int = 10_000) -> Any:
    """An HDF5 dataset (via h5py), lazily, chunked by ``chunk`` items.

    Parameters
    ----------
    path : str or os.PathLike
        The file.
    dataset : str
        The dataset's name inside it.
    chunk : int
        Items per chunk along the first axis, at least 1.

    Returns
    -------
    dask array
        Lazy; the file stays open while the array is in use.

    Examples
    --------
    >>> import pathlib, tempfile
    >>> import h5py, numpy as np, shapematch.dask as smd
    >>> path = pathlib.Path(tempfile.mkdtemp()) / "frames.h5"
    >>> with h5py.File(path, "w") as f:
    ...     _ = f.create_dataset("xyz", data=np.zeros((5, 4, 3)))
    >>> smd.from_hdf5(str(path), "xyz", chunk=2).chunks[0]
    (2, 2, 1)
    """
    import h5py

    check_chunk(chunk)
    f = h5py.File(path, "r")
    ds = f[dataset]
    return da.from_array(ds, chunks=(chunk, *ds.shape[1:]))
