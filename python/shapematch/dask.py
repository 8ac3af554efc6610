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

import os
import re
from typing import Any, NamedTuple

import numpy as np

import shapematch as sm
from shapematch._rmsd_matrix import gigabytes
from shapematch._validate import atom_indices, check_weights, flag

try:
    import dask.array as da
    import dask.base
except ImportError:  # pragma: no cover - exercised only without the extra
    raise ImportError("shapematch.dask needs dask: pip install 'shapematch[dask]'") from None
try:  # the task spec's nodes (dask >= 2024.12); older graphs hold plain tuples
    from dask._task_spec import DataNode as _DataNode
    from dask._task_spec import Task as _Task
except ImportError:  # pragma: no cover - older dask
    _DataNode = _Task = ()  # type: ignore[assignment,misc]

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


class AlignmentArrays(NamedTuple):
    """The fields of :class:`shapematch.Alignment` as lazy dask arrays, from :func:`align`.

    Attributes
    ----------
    rotation : (B, d, d)
    translation : (B, d)
    scale : (B,)
    rmsd : (B,)
    rank : (B,)
        int64.

    Examples
    --------
    >>> import numpy as np, dask.array as da, shapematch.dask as smd
    >>> ref = np.random.default_rng(0).standard_normal((5, 3))
    >>> fits = smd.align(da.from_array(np.stack([ref + 1.0] * 4), chunks=2), ref)
    >>> fits.translation.compute().round(12) + 0.0
    array([[-1., -1., -1.],
           [-1., -1., -1.],
           [-1., -1., -1.],
           [-1., -1., -1.]])
    """

    rotation: Any
    translation: Any
    scale: Any
    rmsd: Any
    rank: Any


def _as_dask(a: Any) -> Any:
    """A dask array whose trailing two axes are single chunks (numpy input: one chunk)."""
    if isinstance(a, da.Array):
        if a.ndim < 2:
            raise ValueError(f"expected points (..., n, d), got shape {a.shape}")
        return a.rechunk({a.ndim - 1: -1, a.ndim - 2: -1})
    return None


def _pair(source: Any, target: Any) -> tuple[Any, np.ndarray | None, bool]:
    """The batched dask operand, the in-memory one (or None), and whether source is batched."""
    s, t = _as_dask(source), _as_dask(target)
    if s is not None and t is not None:
        if s.ndim != 3 or t.ndim != 3:
            raise ValueError(f"expected (B, n, d) arrays, got {s.shape} and {t.shape}")
        if s.shape != t.shape:
            raise ValueError(f"source {s.shape} and target {t.shape} differ")
        return da.stack([s, t.rechunk(s.chunks)], axis=1), None, True
    if s is None and t is None:
        raise TypeError("at least one of source and target must be a dask array")
    batched, other = (s, target) if s is not None else (t, source)
    other = np.asarray(other)
    if batched.ndim < 3 or other.shape != batched.shape[-2:]:
        raise ValueError(
            f"expected a (..., n, d) dask array and an (n, d) array, got {batched.shape} "
            f"and {other.shape}"
        )
    return batched, other, s is not None


def _result_dtype(*arrays: Any) -> np.dtype:
    f32 = all(np.dtype(a.dtype) == np.float32 for a in arrays)
    return np.dtype(np.float32) if f32 else np.dtype(np.float64)


def _operands(block, other, batched_source, stacked):
    """(source, target) of one chunk: split a stacked pair, or put the in-memory operand on
    its side."""
    if stacked:
        return block[:, 0], block[:, 1]
    return (block, other) if batched_source else (other, block)


def _align_block(block, other, batched_source, scale, reflection, stacked, block_info=None):
    src, tgt = _operands(block, other, batched_source, stacked)
    try:
        fit = sm.align(src, tgt, scale=scale, reflection=reflection)
    except ValueError as e:
        raise _global_error(e, block_info) from None
    batch, d = fit.rotation.shape[:-2], fit.rotation.shape[-1]
    return np.concatenate(
        [
            fit.rotation.reshape(*batch, d * d),
            fit.translation,
            fit.scale[..., None],
            fit.rmsd[..., None],
            fit.rank[..., None].astype(fit.rmsd.dtype),
        ],
        axis=-1,
    )


def align(
    source: Any, target: Any, *, scale: bool = False, reflection: bool = False
) -> AlignmentArrays:
    """:func:`shapematch.align` chunk by chunk.

    Parameters
    ----------
    source, target : dask or NumPy array
        A dask array ``(B, n, d)`` chunked along B and an ``(n, d)`` array (either way
        round), or two dask arrays of the same shape.
    scale : bool
        Also fit a uniform scale.
    reflection : bool
        Allow an improper orthogonal map where it fits better.

    Returns
    -------
    AlignmentArrays
        Lazy arrays of every field (``rank`` as int64).

    Examples
    --------
    >>> import numpy as np, dask.array as da, shapematch.dask as smd
    >>> ref = np.random.default_rng(0).standard_normal((5, 3))
    >>> frames = da.from_array(np.stack([ref, ref + 2.0]), chunks=1)
    >>> bool(smd.align(frames, ref).rmsd.max().compute() < 1e-12)
    True
    """
    scale, reflection = flag(scale, "scale"), flag(reflection, "reflection")
    batched, other, batched_source = _pair(source, target)
    stacked = other is None
    d = batched.shape[-1]
    dtype = _result_dtype(batched) if stacked else _result_dtype(batched, other)
    width = d * d + d + 3
    batch = batched.ndim - (3 if stacked else 2)
    packed = batched.map_blocks(
        _align_block,
        other,
        batched_source,
        scale,
        reflection,
        stacked,
        dtype=dtype,
        drop_axis=list(range(batch, batched.ndim)),
        new_axis=[batch],
        chunks=(*batched.chunks[:batch], (width,)),
        meta=np.empty((0,) * batch + (width,), dtype=dtype),
    )
    shape = batched.shape[:batch]
    return AlignmentArrays(
        packed[..., : d * d].reshape(*shape, d, d),
        packed[..., d * d : d * d + d],
        packed[..., d * d + d],
        packed[..., d * d + d + 1],
        packed[..., d * d + d + 2].astype(np.int64),
    )


def _global_error(exc: ValueError, block_info) -> ValueError:
    """The message of a chunk's error with its first index made an index of the whole
    array: ``source[3, 2]`` in a chunk starting at item 1000 is ``source[1003, 2]``."""
    start = block_info[0]["array-location"][0][0] if block_info else 0
    msg = re.sub(r"\[(\d+)", lambda m: f"[{int(m.group(1)) + start}", str(exc), count=1)
    return ValueError(msg)


def _rmsd_block(block, other, batched_source, superpose, stacked, block_info=None):
    src, tgt = _operands(block, other, batched_source, stacked)
    try:
        return sm.rmsd(src, tgt, superpose=superpose)
    except ValueError as e:
        raise _global_error(e, block_info) from None


def rmsd(source: Any, target: Any, *, superpose: bool = True) -> Any:
    """:func:`shapematch.rmsd` chunk by chunk.

    Parameters
    ----------
    source, target : dask or NumPy array
        As in :func:`align`.
    superpose : bool
        After the optimal superposition (the default), else of the coordinates as given.

    Returns
    -------
    dask array, shape (B,)
        Lazy.

    Examples
    --------
    >>> import numpy as np, dask.array as da, shapematch.dask as smd
    >>> ref = np.zeros((4, 3))
    >>> frames = da.from_array(np.stack([ref, ref + 1.0]), chunks=1)
    >>> smd.rmsd(frames, ref, superpose=False).compute()
    array([0.        , 1.73205081])
    """
    superpose = flag(superpose, "superpose")
    batched, other, batched_source = _pair(source, target)
    stacked = other is None
    dtype = _result_dtype(batched) if stacked else _result_dtype(batched, other)
    # Every axis before the points' two is a batch axis, as in the NumPy API.
    batch = batched.ndim - (3 if stacked else 2)
    return batched.map_blocks(
        _rmsd_block,
        other,
        batched_source,
        superpose,
        stacked,
        dtype=dtype,
        drop_axis=list(range(batch, batched.ndim)),
        chunks=batched.chunks[:batch],
        meta=np.empty((0,) * batch, dtype=dtype),
    )


def _stack_of_matrices(a: Any) -> Any:
    if not isinstance(a, da.Array):
        raise TypeError(f"expected a dask array, got {type(a).__name__}")
    if a.ndim != 3 or a.shape[1] != a.shape[2] or a.shape[1] not in (2, 3):
        raise ValueError(f"expected a (B, 2, 2) or (B, 3, 3) dask array, got {a.shape}")
    return a.rechunk({1: -1, 2: -1})


def _svd_block(block, rotations):
    u, s, vh = sm.svd(block, rotations=rotations)
    b, n = len(block), block.shape[-1]
    # Explicit widths: reshape(0, -1) of an empty chunk is ambiguous and fails.
    return np.concatenate([u.reshape(b, n * n), s, vh.reshape(b, n * n)], axis=1)


def svd(a: Any, *, rotations: bool = False) -> tuple[Any, Any, Any]:
    """:func:`shapematch.svd` chunk by chunk.

    Parameters
    ----------
    a : dask array, shape (B, n, n), n in {2, 3}
        The matrices, chunked along B.
    rotations : bool
        ``U`` and ``Vh`` proper rotations (the last singular value signed), as in
        :func:`shapematch.svd`.

    Returns
    -------
    tuple of dask arrays
        Lazy ``(U, S, Vh)``.

    Examples
    --------
    >>> import numpy as np, dask.array as da, shapematch.dask as smd
    >>> a = da.from_array(np.stack([np.diag([3.0, 1.0]), np.diag([1.0, 2.0])]), chunks=1)
    >>> smd.svd(a)[1].compute()
    array([[3., 1.],
           [2., 1.]])
    """
    rotations = flag(rotations, "rotations")
    a = _stack_of_matrices(a)
    n = a.shape[1]
    width = 2 * n * n + n
    dtype = _result_dtype(a) if a.dtype in (np.float32, np.float64) else np.dtype(np.float64)
    packed = a.map_blocks(
        _svd_block,
        rotations,
        dtype=dtype,
        drop_axis=[2],
        chunks=(a.chunks[0], (width,)),
        meta=np.empty((0, width), dtype=dtype),
    )
    b = a.shape[0]
    return (
        packed[:, : n * n].reshape(b, n, n),
        packed[:, n * n : n * n + n],
        packed[:, n * n + n :].reshape(b, n, n),
    )


def _polar_block(block):
    r, s = sm.polar(block)
    b, n = len(block), block.shape[-1]
    return np.concatenate([r.reshape(b, n * n), s.reshape(b, n * n)], axis=1)


def polar(a: Any) -> tuple[Any, Any]:
    """:func:`shapematch.polar` chunk by chunk.

    Parameters
    ----------
    a : dask array, shape (B, n, n), n in {2, 3}
        The matrices, chunked along B.

    Returns
    -------
    tuple of dask arrays
        Lazy ``(rotation, stretch)``.

    Examples
    --------
    >>> import numpy as np, dask.array as da, shapematch.dask as smd
    >>> a = da.from_array(np.stack([np.diag([2.0, 3.0])] * 2), chunks=1)
    >>> smd.polar(a)[1].compute()[0]
    array([[2., 0.],
           [0., 3.]])
    """
    a = _stack_of_matrices(a)
    n = a.shape[1]
    dtype = _result_dtype(a) if a.dtype in (np.float32, np.float64) else np.dtype(np.float64)
    packed = a.map_blocks(
        _polar_block,
        dtype=dtype,
        drop_axis=[2],
        chunks=(a.chunks[0], (2 * n * n,)),
        meta=np.empty((0, 2 * n * n), dtype=dtype),
    )
    b = a.shape[0]
    return packed[:, : n * n].reshape(b, n, n), packed[:, n * n :].reshape(b, n, n)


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

    _check_chunk(chunk)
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


def _local(path: str) -> str:
    """A local path resolved (symlinks followed, also of its missing tail's parents)."""
    return os.path.realpath(os.path.abspath(os.path.expanduser(path)))


def _output_location(store: Any) -> str:
    """Where ``store`` (a path or a URL) will be: a resolved local path, else the URL."""
    if not isinstance(store, (str, os.PathLike)):
        raise TypeError(f"store must be a path (str or os.PathLike), got {type(store).__name__}")
    s = os.fspath(store)
    if s.startswith("file://"):
        s = s[len("file://") :]
    return s.rstrip("/") if "://" in s else _local(s)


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
    return root.rstrip("/") if "://" in root else _local(root)


def _file_of(obj: Any) -> str | None:
    """The file or store an array read by :func:`from_npy`, :func:`from_zarr` or
    :func:`from_hdf5` (or by dask directly) comes from; None for anything else."""
    if isinstance(obj, _Npy):
        return obj.path
    if isinstance(obj, np.memmap):
        return None if obj.filename is None else _local(obj.filename)
    if hasattr(obj, "store") and hasattr(obj, "chunks") and hasattr(obj, "shape"):
        return _store_location(obj)  # a zarr.Array
    file = getattr(obj, "file", None)  # an h5py.Dataset
    name = getattr(file, "filename", None)
    return _local(name) if isinstance(name, str) and hasattr(obj, "shape") else None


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


def _check_chunk(chunk: int) -> None:
    if not isinstance(chunk, (int, np.integer)) or chunk < 1:
        raise ValueError(f"chunk must be a positive number of items, got {chunk!r}")


class _Npy:
    """A ``.npy`` file read slice by slice through a memory map opened per slice. Not the
    memory map itself: ``da.from_array`` copies any array with a ``copy`` method (a memory
    map into memory), and a memory map pickles its whole data to each distributed worker."""

    def __init__(self, path: str) -> None:
        mm = np.load(path, mmap_mode="r")
        self.path, self.shape, self.dtype = _local(path), mm.shape, mm.dtype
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
    _check_chunk(chunk)
    npy = _Npy(path)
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

    _check_chunk(chunk)
    f = h5py.File(path, "r")
    ds = f[dataset]
    return da.from_array(ds, chunks=(chunk, *ds.shape[1:]))
