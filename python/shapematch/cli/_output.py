"""The output rules every command shares.

- Every output is checked against every input before anything is computed: the same file
  (through symlinks or hard links) or an existing file inside an input store is refused
  unless ``--force``; a target that exists but is not a regular file (a folder, a device, a FIFO)
  is always refused; ``-`` is standard output.
- Outputs are all-or-nothing: each is written to a temporary file beside its real target
  (a symlink is written through), and only when all are complete are they renamed, all.
- Temporaries are removed on any failure, on SIGINT and on SIGTERM.
- A new file gets the mode the umask gives; a replaced file keeps its mode.
- A store (a folder, such as Zarr's) is staged as a temporary folder and renamed the same
  way; it is never replaced: one that exists already is refused.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import signal
import stat
import sys
import tempfile
import threading
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

from shapematch.cli._common import Failure

STDOUT = "-"

#: Temporaries not yet renamed, removed on every way out (see ``cleanup``).
_PENDING: set[str] = set()


def _terminate(signum, frame) -> None:
    # As SIGINT raises KeyboardInterrupt: unwind, so that every `finally` removes its files.
    raise SystemExit(128 + signum)


def install_signal_handlers() -> None:
    signal.signal(signal.SIGTERM, _terminate)


@contextlib.contextmanager
def _signals_held() -> Iterator[None]:
    """SIGINT and SIGTERM held until the block ends, then raised again. A blocked signal mask
    is not enough: the kernel hands a signal the main thread blocks to another thread (the
    progress display's), and Python still runs its handler on the main thread at the next
    bytecode. So the handlers themselves are swapped for a recorder (on the main thread, the
    only one Python runs handlers on)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    held: list[int] = []
    previous = {
        s: signal.signal(s, lambda signum, frame: held.append(signum))
        for s in (signal.SIGINT, signal.SIGTERM)
    }
    try:
        yield
    finally:
        for s, handler in previous.items():
            signal.signal(s, signal.SIG_DFL if handler is None else handler)
        for signum in held:
            signal.raise_signal(signum)


def cleanup() -> None:
    for tmp in list(_PENDING):
        try:
            if os.path.isdir(tmp) and not os.path.islink(tmp):
                shutil.rmtree(tmp)
            else:
                os.unlink(tmp)
        except OSError:
            pass
        _PENDING.discard(tmp)


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


@dataclass
class _Planned:
    path: str
    option: str
    real: str
    data: bytes | None = None
    write: Callable[[str], None] | None = None
    store: bool = False


class Outputs:
    """The outputs of one command: ``plan`` each (checked at once), give each its content
    (``put`` bytes or ``put_file`` a function writing a path), then ``commit``."""

    def __init__(self, inputs: Sequence[str | os.PathLike[str]], force: bool) -> None:
        self._inputs = [Path(p) for p in inputs]
        self._force = force
        self._planned: dict[str, _Planned] = {}

    def plan(self, path: str | os.PathLike[str], option: str, store: bool = False) -> str:
        """Check one output (with ``store``, a folder that must not exist yet); returns the
        key to give its content under."""
        p = os.fspath(path)
        if store and os.path.lexists(p):
            raise Failure(f"{option} {p}: exists; a store is never replaced, remove it first")
        if p == STDOUT:
            if any(o.path == STDOUT for o in self._planned.values()):
                raise Failure(f"{option} -: standard output is already an output")
            self._planned[p] = _Planned(p, option, STDOUT)
            return p
        real = os.path.realpath(p)
        try:
            st = os.stat(real)
        except FileNotFoundError:
            st = None
        except OSError as e:
            raise Failure(f"{p}: cannot write ({e.strerror or e})") from None
        if st is not None and not stat.S_ISREG(st.st_mode):
            kind = "a folder" if stat.S_ISDIR(st.st_mode) else "not a regular file"
            raise Failure(f"{option} {p}: is {kind}; outputs are regular files")
        if not os.path.isdir(os.path.dirname(real) or "."):
            if os.path.islink(p):  # written through: the link's target folder is missing
                raise Failure(
                    f"{option} {p}: cannot write (a link to {os.readlink(p)}, whose folder "
                    "does not exist)"
                )
            raise Failure(f"{option} {p}: cannot write (folder {Path(p).parent} does not exist)")
        for other in self._planned.values():
            if other.real == real:
                raise Failure(f"{option} {p}: the same file as {other.option} {other.path}")
        if not self._force:
            for inp in self._inputs:
                if self._clashes(real, st, inp):
                    raise Failure(
                        f"{option} {p}: would overwrite the input {inp}; use --force to allow it"
                    )
        self._planned[p] = _Planned(p, option, real, store=store)
        return p

    @staticmethod
    def _clashes(real: str, st: os.stat_result | None, inp: Path) -> bool:
        try:
            ist = os.stat(inp)
        except OSError:
            return False
        if st is not None and (st.st_dev, st.st_ino) == (ist.st_dev, ist.st_ino):
            return True
        # Inside an input folder (a store), only an existing file is one of its parts: a new
        # file there overwrites nothing (a plain folder is no input the commands read).
        store = os.path.realpath(inp)
        inside = (real + os.sep).startswith(store + os.sep)
        return st is not None and stat.S_ISDIR(ist.st_mode) and inside

    def put(self, key: str, data: bytes) -> None:
        self._planned[key].data = data

    def put_file(self, key: str, write: Callable[[str], None]) -> None:
        """``write(path)`` writes the output at ``path`` (a temporary with the same suffix,
        so that writers choosing a format by extension choose the right one)."""
        if key == STDOUT:
            raise Failure(f"{self._planned[key].option} -: this output cannot go to stdout")
        self._planned[key].write = write

    def commit(self) -> None:
        """Write every output to its temporary, then rename them all into place."""
        staged: list[tuple[str, _Planned]] = []
        try:
            for out in self._planned.values():
                if out.real == STDOUT:
                    continue
                staged.append((self._stage(out), out))
            for tmp, out in staged:
                os.replace(tmp, out.real)
                _PENDING.discard(tmp)
        except OSError as e:
            raise Failure(f"{out.path}: cannot write ({e.strerror or e})") from None
        finally:
            cleanup()
        data = self._planned[STDOUT].data if STDOUT in self._planned else None
        if data is not None:
            sys.stdout.buffer.write(data)
            sys.stdout.flush()

    def _stage(self, out: _Planned) -> str:
        folder, name = os.path.split(out.real)
        suffix = Path(name).suffix
        if out.store:
            return self._stage_store(out, folder, name, suffix)
        # A signal between creating the temporary and registering it would leave it behind
        # (the CLI tests signal the moment the file appears): hold them off until then.
        with _signals_held():
            fd, tmp = tempfile.mkstemp(
                dir=folder or ".", prefix=f".{name}.", suffix=f".tmp{suffix}"
            )
            _PENDING.add(tmp)
        try:
            mode = stat.S_IMODE(os.stat(out.real).st_mode)
        except FileNotFoundError:
            mode = 0o666 & ~_umask()
        os.fchmod(fd, mode)
        with os.fdopen(fd, "wb") as fh:
            if out.data is not None:
                fh.write(out.data)
        if out.write is not None:
            try:
                out.write(tmp)
            except (OSError, ValueError) as e:
                raise Failure(f"{out.path}: cannot write ({_reason(e)})") from None
        return tmp

    @staticmethod
    def _stage_store(out: _Planned, folder: str, name: str, suffix: str) -> str:
        with _signals_held():
            tmp = tempfile.mkdtemp(dir=folder or ".", prefix=f".{name}.", suffix=f".tmp{suffix}")
            _PENDING.add(tmp)
        os.chmod(tmp, 0o777 & ~_umask())
        if out.write is not None:
            try:
                out.write(tmp)
            except (OSError, ValueError) as e:
                raise Failure(f"{out.path}: cannot write ({_reason(e)})") from None
        return tmp


def _reason(e: Exception) -> str:
    text = e.strerror if isinstance(e, OSError) and e.strerror else str(e)
    return " ".join(text.split())
