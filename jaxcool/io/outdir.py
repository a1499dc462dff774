"""The output-folder policy of every command, and atomic file writes.

- ``prepare(out, force=..., resume=...)`` runs before any computation: the folder must be
  creatable and writable; a folder that already holds files is refused (``ValueError``, one
  line) unless ``force`` (the files jaxcool wrote there are deleted first) or ``resume`` (the
  command continues the run that is there).
- Every file jaxcool writes goes through ``atomic_write`` (a temporary name in the same folder,
  then ``os.replace``), so an interrupted run never leaves a half-written file, and is listed in
  that folder's manifest ``.jaxcool-files``. ``--force`` deletes only what the manifests list:
  a user's own files in the folder are never touched.
"""

from __future__ import annotations

import dataclasses
import os
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

#: The manifest of each folder jaxcool writes to: one file name per line.
MANIFEST = ".jaxcool-files"
_TMP_SUFFIX = ".jaxcool-tmp"


@dataclasses.dataclass
class OutDir:
    """A prepared output folder; ``created``: the top-most folder ``prepare`` made (or None)."""

    path: Path
    created: Path | None = None

    def discard_if_empty(self) -> None:
        """Remove the folders ``prepare`` made if the run wrote nothing (a failed command must
        not leave an empty ``--out`` behind)."""
        if self.created is None:
            return
        p = self.path
        while True:
            try:
                p.rmdir()
            except OSError:
                return
            if p == self.created:
                return
            p = p.parent


def _listed(folder: Path) -> list[str]:
    m = folder / MANIFEST
    return m.read_text().split("\n") if m.is_file() else []


def jaxcool_files(folder: Path) -> list[Path]:
    """Every file under ``folder`` that a jaxcool manifest lists (the manifests included)."""
    out: list[Path] = []
    for m in sorted(folder.rglob(MANIFEST)):
        out += [m.parent / n for n in _listed(m.parent) if n] + [m]
    return out


def clear(folder: Path) -> int:
    """Delete the files jaxcool wrote under ``folder`` (and its leftover temporary files), then
    the sub-folders left empty; returns the number of files deleted."""
    n = 0
    for f in jaxcool_files(folder) + sorted(folder.rglob(f"*{_TMP_SUFFIX}")):
        if f.is_file() or f.is_symlink():
            f.unlink()
            n += 1
    for d in sorted((d for d in folder.rglob("*") if d.is_dir()), key=lambda d: -len(d.parts)):
        try:
            d.rmdir()  # only succeeds when empty
        except OSError:
            pass
    return n


def _describe(entries: list[Path]) -> str:
    names = sorted(e.name + ("/" if e.is_dir() else "") for e in entries)
    more = f" and {len(names) - 3} more" if len(names) > 3 else ""
    return ", ".join(names[:3]) + more


def prepare(out: str | Path, force: bool = False, resume: bool = False, flag: str = "--out",
            resumable: bool = False) -> OutDir:  # fmt: skip
    """Apply the output-folder policy to ``out`` (see the module docstring); raises
    ``ValueError`` naming ``flag``, the folder and what to do. ``resumable``: the command has
    a ``--resume`` (named in the refusal)."""
    p = Path(out)
    if p.exists() and not p.is_dir():
        raise ValueError(f"{flag} {p}: is a file, not a folder; give a folder to write into")
    top = next((q for q in [p, *p.parents] if q.exists()), None)
    created = None
    if not p.exists():
        parts = [q for q in [p, *p.parents] if not q.exists()]
        created = parts[-1] if parts else None
    try:
        p.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise ValueError(f"{flag} {p}: cannot create the folder ({e.strerror or e}"
                         f"{'' if top is None else f'; nearest existing folder: {top}'})") from None  # fmt: skip
    od = OutDir(p, created)
    try:
        fd, tmp = tempfile.mkstemp(dir=p, prefix=".write-test", suffix=_TMP_SUFFIX)
        os.close(fd)
        os.unlink(tmp)
    except OSError as e:
        od.discard_if_empty()
        raise ValueError(f"{flag} {p}: the folder is not writable ({e.strerror or e})") from None
    entries = [e for e in p.iterdir()]
    if entries and not resume:
        if not force:
            alt = ", --resume to continue the run there" if resumable else ""
            raise ValueError(f"{flag} {p}: the folder is not empty ({_describe(entries)}); use "
                             f"--force to replace the files jaxcool wrote there{alt}, or "
                             "another --out")  # fmt: skip
        clear(p)
    return od


def _record(path: Path) -> None:
    names = _listed(path.parent)
    if path.name in names:
        return
    text = "\n".join([n for n in names if n] + [path.name]) + "\n"
    _replace(path.parent / MANIFEST, lambda t: t.write_text(text))


def _replace(path: Path, write: Callable[[Path], Any]) -> None:
    tmp = path.with_name(f".{path.name}.{os.getpid()}{_TMP_SUFFIX}")
    try:
        write(tmp)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def atomic_write(path: str | Path, write: Callable[[Path], Any]) -> Path:
    """``write(tmp)`` writes the whole file to a temporary name beside ``path``, which then
    replaces ``path`` in one step; the file is listed in its folder's manifest."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    _replace(path, write)
    _record(path)
    return path


def write_text(path: str | Path, text: str) -> Path:
    """``text`` to ``path``, atomically."""
    return atomic_write(path, lambda t: t.write_text(text))


def write_npz(path: str | Path, compressed: bool = True, **arrays: Any) -> Path:
    """NumPy arrays to ``path`` (an ``.npz``), atomically."""
    import numpy as np  # deferred: numpy only when arrays are written

    save = np.savez_compressed if compressed else np.savez

    def w(t: Path) -> None:
        with open(t, "wb") as f:  # a file object: np.savez would append ".npz" to a name
            save(f, **arrays)

    return atomic_write(path, w)
