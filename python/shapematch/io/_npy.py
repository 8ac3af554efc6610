"""NumPy ``.npy``: the original header and order kept, the transformed data written."""

from __future__ import annotations

import io
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from shapematch._text import one_line
from shapematch.io._base import PointFileError, Transform


@dataclass(frozen=True)
class NpyContext:
    header: bytes  # magic and header of the original, kept when the dtype stays
    dtype: np.dtype
    shape: tuple[int, ...]
    fortran: bool

    def line_of(self, frame: int, atom: int) -> str:
        return f"[{frame}, {atom}]" if len(self.shape) == 3 else f"[{atom}]"

    def render(self, path: Path, transform: Transform) -> tuple[bytes, str | None]:
        a = np.load(path, allow_pickle=False)
        d = a.shape[-1]
        moved = np.asarray(transform(a.reshape(-1, d).astype(np.float64))).reshape(a.shape)
        if self.dtype.kind == "f":
            data = moved.astype(self.dtype)
            # A Fortran-ordered array's bytes are those of its transpose in C order.
            return self.header + (data.T if self.fortran else data).tobytes(), None
        buf = io.BytesIO()
        np.save(buf, moved.astype(np.float64))
        note = f"{path} holds {self.dtype} coordinates: written as float64"
        return buf.getvalue(), note

    def render_reordered(
        self, path: Path, transform: Transform, order: np.ndarray
    ) -> tuple[bytes, str | None]:
        def moved_in_order(points: np.ndarray) -> np.ndarray:
            # Rows come frame by frame: each frame's atoms put in order.
            p = np.asarray(transform(points)).reshape(-1, len(order), points.shape[-1])
            return p[:, order].reshape(points.shape)

        return self.render(path, moved_in_order)


def read(p: Path):
    with open(p, "rb") as fh:
        magic = fh.read(6)
        fh.seek(0)
        if magic[:4] == b"PK\x03\x04":
            raise PointFileError(f"{p}: an .npz archive, not a .npy array")
        try:
            version = np.lib.format.read_magic(fh)
            read_header = (
                np.lib.format.read_array_header_1_0
                if version == (1, 0)
                else np.lib.format.read_array_header_2_0
            )
            _, fortran, dtype = read_header(fh)
            size = fh.tell()
            fh.seek(0)
            header = fh.read(size)
        except ValueError as e:
            raise PointFileError(f"{p}: not a .npy array ({one_line(e)})") from None
    if dtype.kind not in "fiu":
        raise PointFileError(f"{p}: expected real coordinates, got dtype {dtype}")
    try:
        a = np.load(p, allow_pickle=False)
    except ValueError as e:
        raise PointFileError(f"{p}: not a readable .npy array ({one_line(e)})") from None
    if a.ndim not in (2, 3) or a.shape[-1] not in (2, 3):
        raise PointFileError(f"{p}: expected shape (n, 2|3) or (frames, n, 2|3), got {a.shape}")
    ctx = NpyContext(header, dtype, a.shape, fortran)
    return (a[None] if a.ndim == 2 else a), ctx
