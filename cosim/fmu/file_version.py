"""Which version of a file a per-process memo saw: the build check, the parsed model descriptions and
the unpacked FMUs each keep their work for a file until this changes."""

from __future__ import annotations

import os
from pathlib import Path

__all__ = ["file_version"]


def file_version(path: str | Path) -> tuple:
    """(path as given, mtime in ns, size in bytes, inode) of the file; OSError if it is not there.

    A file rewritten in place keeps its inode but changes its mtime or size; one replaced by a
    rename (how the builds write) gets a new inode."""
    st = os.stat(path)
    return (str(path), st.st_mtime_ns, st.st_size, st.st_ino)
