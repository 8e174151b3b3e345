"""Output files written whole or not at all, and the picture and video formats the toolkit writes.

Every result file (certificates, summary.json, report.md, cases.csv, figures, videos) is written to
a temporary file in the target's own folder, flushed to disk and then moved onto the target with
`os.replace` (atomic on POSIX within one file system): a run killed while writing leaves the earlier
file intact or the new one whole, never a truncated one. The temporary name keeps the target's
suffix, so writers that choose a format by extension (matplotlib, the animation writers) see it.
"""
from __future__ import annotations

import os
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from .errors import ApexError

FIGURE_FORMATS = ("png", "svg", "pdf")
VIDEO_FORMATS = ("gif", "mp4")


def check_format(path: Path | str, formats: tuple[str, ...], flag: str = "--out") -> str:
    """The format (suffix without the dot, lower case) of `path`; ApexError naming the supported
    ones when it is not among `formats` (checked before any work)."""
    suffix = Path(path).suffix.lower().lstrip(".")
    if suffix not in formats:
        raise ApexError(f"{flag} {path}: unsupported format {('.' + suffix) if suffix else '(no suffix)'}; "
                        f"supported: {', '.join('.' + f for f in formats)}")
    return suffix


@contextmanager
def replacing(path: Path | str) -> Iterator[Path]:
    """A temporary path beside `path` to write to; on a normal exit it is synced and moved onto
    `path`, on an exception removed (an earlier `path` is left as it was)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.stem}.{os.getpid()}.partial{path.suffix}")
    try:
        yield tmp
        with open(tmp, "rb") as fh:
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    _sync_folder(path.parent)


def _sync_folder(folder: Path) -> None:
    """Make the rename itself durable (POSIX; a no-op where folders cannot be opened)."""
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def write_text(path: Path | str, text: str) -> None:
    """Write `text` (UTF-8) to `path` whole or not at all."""
    with replacing(path) as tmp:
        tmp.write_text(text, encoding="utf-8")


def write_with(path: Path | str, writer: Callable[[Path], Any]) -> None:
    """Call `writer(tmp)` to write the file, then move it onto `path` (whole or not at all)."""
    with replacing(path) as tmp:
        writer(tmp)
