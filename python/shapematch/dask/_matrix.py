"""The all-vs-all RMSD matrix of frames bigger than memory, block by block into a Zarr
store that no input is read from."""

from __future__ import annotations

import os
from typing import Any

import numpy as np

import shapematch as sm
from shapematch._rmsd_matrix import gigabytes
from shapematch._validate import atom_indices, check_weights, flag
from shapematch.dask._sources import Npy, check_chunk, local_path

try:
    import dask.array as da
except ImportError:  # pragma: no cover - exercised only without the extra
    raise ImportError("shapematch.dask needs dask: pip install 'shapematch[dask]'") from None
try:  # the task spec's nodes (dask >= 2024.12); older graphs hold plain tuples
    from dask._task_spec import DataNode as _DataNode
    from dask._task_spec import Task as _Task
except ImportError:  # pragma: no cover - older dask
    _DataNode = _Task = ()  # type: ignore[assignment,misc]


def _matrix_block(rows, cols, weights, store, i0, j0):
    """Write the block of pairs (frames ``i0 + …`` of ``rows``, frames ``j0 + …`` of
    ``cols``) of the square matrix, and its transpose across the diagonal. The NumPy call
    computes every pair the way :func:`shapematch.rmsd_matrix` does, so the bits agree."""
    import zarr

    z = zarr.open_array(store, mode="r+")
    if i0 == j0:
        z[i0 : i0 + len(rows), i0 : i0 + len(rows)] = sm.rmsd_matrix(
            rows, weights=weights, condensed=False
        )
        return
    block = sm.rmsd_matrix(rows, cols, weights=weights)
    z[i0 : i0 + len(rows), j0 : j0 + len(cols)] = block
    z[j0 : j0 + len(cols), i0 : i0 + len(rows)] = block.T


def rmsd_matrix(
    a: Any,
    *,
    chunk: int,
    store: str,
    weights: Any = None,
    atoms: Any = None,
    overwrite: bool = False,
) -> Any:
    """:func:`shapematch.rmsd_matrix` of frames bigger than memory, into a Zarr store.

    The square ``(B, B)`` matrix is cut into ``(chunk, chunk)`` blocks, the Zarr store's
    chunks: one task per block on or above the diagonal computes it from two chunks of
    frames and writes it and its mirror image, so a worker holds two chunks of frames and
    two blocks. Runs on the active scheduler (a ``dask.distributed`` client if one is set)
    and returns the stored matrix as a lazy dask array; its values are bit-identical to
    ``sm.rmsd_matrix(a, condensed=False)`` in memory at the same SIMD level.

    Parameters
    ----------
    a : dask or NumPy array, shape (B, n, d)
        The frames (rechunked to ``chunk`` frames along B).
    chunk : int
        Frames per block side, at least 1; more than B is taken as B (one block, the whole
        matrix in memory). Each task holds two chunks of frames and two blocks.
    store : str or os.PathLike
        Path (or URL) of the Zarr store to create: never the input's own store (a file
        or store the frames are read from), one inside it or one holding it, through
        symlinks too (``ValueError``, before anything is written).
    weights, atoms
        As in :func:`shapematch.rmsd_matrix`.
    overwrite : bool
        Replace an existing store (else an existing one is an error).

    Raises
    ------
    ValueError
        As :func:`shapematch.rmsd_matrix`; a NaN or infinite frame is named after one pass
        over the frames and before any pair is computed; a ``store`` that overlaps an input.
    MemoryError
        A task runs out of memory (the message gives what each task holds).

    Returns
    -------
    dask array, shape (B, B)
        The stored matrix, read lazily from ``store``.

    Examples
    --------
    >>> import pathlib, tempfile
    >>> import numpy as np, shapematch, shapematch.dask as smd
    >>> frames = np.random.default_rng(0).standard_normal((6, 10, 3)).astype(np.float32)
    >>> store = pathlib.Path(tempfile.mkdtemp()) / "rmsd.zarr"
    >>> m = smd.rmsd_matrix(frames, chunk=4, store=str(store)).compute()
    >>> bool((m == shapematch.rmsd_matrix(frames, condensed=False)).all())
    True
    """
    import dask
    import zarr

    check_chunk(chunk)
    overwrite = flag(overwrite, "overwrite")
    target = _output_location(store)
    _check_apart(target, _input_locations(a), store)
    frames = a if isinstance(a, da.Array) else da.from_array(np.asarray(a))
    if frames.ndim != 3 or frames.shape[-1] not in (2, 3) or frames.shape[1] == 0:
        raise ValueError(f"a must have shape (frames, n, 2|3), got shape {frames.shape}")
    if np.dtype(frames.dtype).kind not in "fiub":
        raise TypeError(f"a must be a real numeric array, got dtype {frames.dtype}")
    count, n = frames.shape[:2]
    idx = atom_indices(atoms, n, "atoms")
    if idx is not None:
        frames = frames[:, idx]
    # Either byte order: float32 stays float32, as in memory.
    f32 = np.dtype(frames.dtype).newbyteorder("=") == np.float32
    dtype = np.float32 if f32 else np.float64
    chunk = max(1, min(int(chunk), count))  # a block beyond the matrix is the matrix
    frames = frames.astype(dtype).rechunk((chunk, -1, -1))
    w = check_weights(weights, frames.shape[1], "fitted atom", dtype)
    item = np.dtype(dtype).itemsize
    per_task = 2 * chunk * (frames.shape[1] * frames.shape[2] + chunk) * item
    try:
        bad = np.flatnonzero((~da.isfinite(frames)).any(axis=(1, 2)).compute())
    except MemoryError:
        raise _out_of_memory(chunk, per_task) from None
    if len(bad):
        atom = int(np.flatnonzero(~np.isfinite(frames[bad[0]].compute()).all(axis=1))[0])
        atom = atom if idx is None else int(idx[atom])
        raise ValueError(f"a[{bad[0]}] (frame {bad[0]}, atom {atom}) is NaN or infinite")
    try:
        zarr.create_array(
            store, shape=(count, count), chunks=(chunk, chunk), dtype=dtype, overwrite=overwrite
        )
    except (zarr.errors.ContainsArrayError, zarr.errors.ContainsGroupError):
        raise ValueError(f"{store} already holds Zarr data; overwrite=True replaces it") from None
    write = dask.delayed(_matrix_block, pure=False)
    blocks = frames.to_delayed().ravel()
    tasks = [
        write(blocks[bi], None if bj == bi else blocks[bj], w, store, bi * chunk, bj * chunk)
        for bi in range(len(blocks))
        for bj in range(bi, len(blocks))
    ]
    try:
        dask.compute(*tasks)
    except MemoryError:
        raise _out_of_memory(chunk, per_task) from None
    return da.from_zarr(store)


def _out_of_memory(chunk: int, per_task: int) -> MemoryError:
    return MemoryError(
        f"rmsd_matrix: out of memory with chunk={chunk}: each task holds two chunks of "
        f"frames and two ({chunk}, {chunk}) blocks, {gigabytes(per_task)} (one task per thread)"
    )


def _output_location(store: Any) -> str:
    """Where ``store`` (a path or a URL) will be: a resolved local path, else the URL."""
    if not isinstance(store, (str, os.PathLike)):
        raise TypeError(f"store must be a path (str or os.PathLike), got {type(store).__name__}")
    s = os.fspath(store)
    if s.startswith("file://"):
        s = s[len("file://") :]
    return s.rstrip("/") if "://" in s else local_path(s)


def _store_location(z: Any) -> str | None:
    """Where the store of the Zarr array ``z`` lives (its root: writing anywhere in it
    changes the input store, also beside a component), as :func:`_output_location` names
    places; None for a store in memory."""
    st = z.store
    root = getattr(st, "root", None)  # LocalStore
    if root is None and isinstance(getattr(st, "path", None), str):
        fs = getattr(st, "fs", None)  # FsspecStore (how dask opens a path); zarr 2's stores
        protocol = getattr(fs, "protocol", "file") if fs is not None else "file"
        protocol = protocol if isinstance(protocol, str) else protocol[0]
        local = protocol in ("file", "local")
        root = st.path if local else f"{protocol}://{st.path}"
    if root is None:
        return None
    root = os.fspath(root)
    return root.rstrip("/") if "://" in root else local_path(root)


def _file_of(obj: Any) -> str | None:
    """The file or store an array read by :func:`from_npy`, :func:`from_zarr` or
    :func:`from_hdf5` (or by dask directly) comes from; None for anything else."""
    if isinstance(obj, Npy):
        return obj.path
    if isinstance(obj, np.memmap):
        return None if obj.filename is None else local_path(obj.filename)
    if hasattr(obj, "store") and hasattr(obj, "chunks") and hasattr(obj, "shape"):
        return _store_location(obj)  # a zarr.Array
    file = getattr(obj, "file", None)  # an h5py.Dataset
    name = getattr(file, "filename", None)
    return local_path(name) if isinstance(name, str) and hasattr(obj, "shape") else None


def _input_locations(a: Any) -> set[str]:
    """Every file or store ``a`` reads: an array itself, or the arrays a dask graph holds
    (``from_array`` puts its source in the graph, as a value of its own or inlined in
    each task, wrapped in the task spec's nodes)."""
    found: set[str] = set()
    seen: set[int] = set()
    todo: list[Any] = [a]
    if isinstance(a, da.Array):
        todo = list(dict(a.__dask_graph__()).values())
    while todo:
        obj = todo.pop()
        if id(obj) in seen or isinstance(obj, (str, bytes, int, float, slice, type(None))):
            continue
        seen.add(id(obj))
        where = _file_of(obj)
        if where is not None:
            found.add(where)
        elif isinstance(obj, (tuple, list, set, frozenset)):
            todo += obj
        elif isinstance(obj, dict):
            todo += obj.values()
        elif isinstance(obj, _Task):
            todo += [*obj.args, *obj.kwargs.values()]
        elif isinstance(obj, _DataNode):
            todo.append(obj.value)
    return found


def _check_apart(target: str, sources: set[str], store: Any) -> None:
    """Refuse an output that is an input, lies inside one or holds one (creating it, with
    ``overwrite``, would first delete what the blocks are computed from)."""
    for src in sorted(sources):
        a, b = target.rstrip("/") + "/", src.rstrip("/") + "/"
        if a.startswith(b) or b.startswith(a):
            how = "is" if a == b else "lies inside" if a.startswith(b) else "holds"
            raise ValueError(
                f"store {os.fspath(store)!r} {how} the input {src}: the matrix would overwrite "
                "the frames it is computed from; write it elsewhere"
            )
