"""One error type for bad user input: it always names the file and the field; and the output-folder helpers
(:func:`check_out_dir`, :func:`ensure_dir`) that turn a path the file system refuses into one."""

from __future__ import annotations

import errno
import os
import stat
import tempfile
from pathlib import Path


class BenchError(Exception):
    """A user-facing error rendered as one line: ``<file>: <field>: <message>``.

    The CLI catches it, prints the line to stderr and exits with status 2, having written nothing.
    """

    def __init__(self, message: str, file: str | Path | None = None, field: str | None = None) -> None:
        self.file = str(file) if file is not None else None
        self.field = field
        self.message = message
        super().__init__(str(self))

    def __str__(self) -> str:
        parts = [p for p in (self.file, self.field) if p]
        return ": ".join([*parts, self.message])


# -- output folders --------------------------------------------------------------------------------------------
#: Paths longer than this are shown shortened in error lines (the head and the tail, with the length).
_SHOW_MAX = 160


def show_path(path: str | Path) -> str:
    """``path`` as an error line names it: whole, or for a very long one its head and tail and its length."""
    text = str(path)
    if len(text) <= _SHOW_MAX:
        return text
    return f"{text[:90]}...{text[-50:]} ({len(text)} characters)"


def _limit(path: str | Path, name: str, default: int) -> int:
    try:
        return int(os.pathconf(path, name))
    except (OSError, ValueError):
        return default


def _os_reason(exc: OSError) -> str:
    reasons = {
        errno.ENAMETOOLONG: "file name too long",
        errno.EROFS: "read-only file system",
        errno.EACCES: "permission denied",
        errno.EPERM: "not permitted (read-only or immutable folder?)",
        errno.ENOTDIR: "a part of the path is a file, not a folder",
        errno.EEXIST: "exists and is not a folder",
        errno.ENOSPC: "no space left on the device",
        errno.EDQUOT: "disk quota exceeded",
    }
    return reasons.get(exc.errno or 0, exc.strerror or type(exc).__name__)


def os_error(exc: OSError, path: str | Path, field: str | None = None, doing: str = "cannot write") -> BenchError:
    """The one-line BenchError for an OSError met while creating or writing ``path``."""
    return BenchError(f"{doing} ({_os_reason(exc)})", show_path(path), field)


def check_out_dir(path: str | Path, field: str | None = "--out", writable: bool = True) -> None:
    """Refuse, without creating anything, an output folder that cannot be created or written: a path or a path
    component too long for the file system, a file where a folder is needed (the folder itself or one above
    it), and with ``writable`` a read-only or otherwise unwritable folder (probed with an anonymous temporary
    file in the nearest existing folder). Raises BenchError naming ``path`` and ``field``."""
    p = Path(os.path.abspath(path))
    shown = show_path(path)
    path_max = _limit("/", "PC_PATH_MAX", 4096)
    if len(os.fsencode(str(p))) >= path_max:
        raise BenchError(f"path too long for the file system (limit {path_max - 1} bytes)", shown, field)
    name_max = _limit("/", "PC_NAME_MAX", 255)
    long_part = next((part for part in p.parts if len(os.fsencode(part)) > name_max), None)
    if long_part is not None:
        raise BenchError(
            f"a folder or file name of {len(long_part)} characters (the file system allows {name_max})", shown, field
        )
    here = p
    while True:  # the nearest folder (or file) that exists
        try:
            st = os.stat(here)
            break
        except (FileNotFoundError, NotADirectoryError):
            if here.parent == here:
                raise BenchError("no existing folder above it", shown, field) from None
            here = here.parent
        except OSError as exc:
            raise os_error(exc, path, field, "cannot use") from None
    if not stat.S_ISDIR(st.st_mode):
        where = "exists and is a file" if here == p else f"{show_path(here)} is a file"
        raise BenchError(f"{where}, not a folder", shown, field)
    if not writable:
        return
    try:  # an anonymous file where the O_TMPFILE flag is supported: nothing appears in the folder
        with tempfile.TemporaryFile(dir=here):
            pass
    except OSError as exc:
        which = "" if here == p else f" in {show_path(here)}"
        raise os_error(exc, path, field, f"cannot write{which}") from None


def ensure_dir(path: str | Path, field: str | None = "--out") -> Path:
    """Create the output folder ``path`` (and its parents) or raise one BenchError naming it (see
    :func:`check_out_dir`); returns it as a Path."""
    check_out_dir(path, field)
    p = Path(path)
    try:
        p.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise os_error(exc, path, field, "cannot create") from None
    return p
