"""One way to write a file so that a reader sees either the old file or the whole new one."""
from __future__ import annotations

import errno
import os
import secrets
from pathlib import Path
from typing import BinaryIO, Callable

# What a plain open(path, "w") asks for; the kernel takes the process umask off it (0o644 under the
# usual 022), so other users, a TensorBoard run as another user, an NFS share or a Docker host mount
# can read the run's files. (tempfile.mkstemp asks for 0o600: private files.)
FILE_MODE = 0o666


class WriteError(OSError):
    """A write that failed (a full disk, ENOSPC; an I/O error, EIO; ...), naming the file it was for.
    The file is as it was before the write (write_atomic), so a run stopped by it resumes."""

    def __init__(self, path: str | Path, cause: OSError):
        super().__init__(cause.errno, cause.strerror or str(cause))
        self.path = self.filename = str(path)

    def __str__(self) -> str:
        code = errno.errorcode.get(self.errno or 0)
        return f"cannot write {self.path}: {self.strerror}" + (f" ({code})" if code else "")

    def __reduce__(self):  # pickled whole (a Ray actor's write error reaches the driver as this)
        return WriteError, (self.path, OSError(self.errno, self.strerror))


def _create_beside(path: Path) -> tuple[int, Path]:
    """A new, empty temporary file in path's folder, created with FILE_MODE (the umask applies)."""
    for _ in range(100):
        tmp = path.with_name(f".{path.name}.{secrets.token_hex(4)}.tmp")
        try:
            return os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_BINARY", 0), FILE_MODE), tmp
        except FileExistsError:
            continue
    raise FileExistsError(f"no free temporary name beside {path} after 100 tries")


def write_atomic(path: str | Path, write: Callable[[BinaryIO], None]) -> None:
    """`write(f)` into a temporary file beside `path`, fsync, then rename it over `path` (a crash
    leaves the old file or none, never half of one; the temporary file is removed on failure).
    The file gets the mode a plain open() would give it: 0o666 less the umask. An OSError on the
    way (a full disk, an I/O error) is raised as WriteError naming `path`."""
    path = Path(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = _create_beside(path)
    except OSError as err:
        raise WriteError(path, err) from err
    try:
        with os.fdopen(fd, "wb") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException as err:
        if os.path.exists(tmp):
            os.unlink(tmp)
        if isinstance(err, OSError) and not isinstance(err, WriteError):
            raise WriteError(path, err) from err
        raise


def write_text_atomic(path: str | Path, text: str) -> None:
    write_atomic(path, lambda f: f.write(text.encode()))
