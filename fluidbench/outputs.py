"""The files a command writes: their paths checked before any work starts, each file written
whole or not at all.

A file is written under a temporary name in its own folder and renamed over the target once
complete (:func:`atomic`), so a full disk, a kill or an interrupt leaves the previous file
intact and never a torn one.  :data:`written` lists what this process finished writing: what an
interrupted command can truthfully say it kept.
"""

from __future__ import annotations

import contextlib
import os
import tempfile
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import BinaryIO

from fluidbench.errors import InputError, OutputError

#: Files completely written by this process, in order.
written: list[Path] = []

_UMASK = os.umask(0o022)
os.umask(_UMASK)


def _same(a: Path, b: Path) -> bool:
    try:
        return a.exists() and b.exists() and os.path.samefile(a, b)
    except OSError:
        return False


#: The names of the files fluidbench reads back (a state, a field): a file of another
#: format under one of them would be refused, or misread, by the command that reads it.
READ_BACK = {".npz": "an .npz (a state or a field)", ".npy": "a .npy array"}


def output_file(path: str | Path, option: str = "--out", suffix: str | None = None,
                inputs: Sequence[str | Path] = (), refuse: Sequence[str] = ()) -> Path:
    """An output file, checked before the work: its folder exists or can be made and is
    writable, it is not a folder, and it is none of the command's ``inputs``.  ``suffix`` is
    appended to a name that has none (``state`` -> ``state.npz``, as NumPy would); a name
    ending in one of ``refuse`` (a format of :data:`READ_BACK` that this file is not) is
    refused."""
    out = _path(path, option)
    named = out.suffix.lower()
    if named in refuse:
        raise InputError(f"{option} {path}: names {READ_BACK.get(named, named)}, but this "
                         f"writes {suffix}; give a name ending in {suffix}")
    text = str(path)
    if out.name in ("", ".", "..") or text.endswith(("/", "/.", "/..")) or text in (".", ".."):
        raise InputError(f"{option} {path}: expected a file name, not a folder")
    if out.exists() and not out.is_file() and not out.is_dir():
        # /dev/null, a pipe: a file is renamed over a path, never written into one
        raise InputError(f"{option} {path}: {out} is not a regular file")
    if suffix is not None and out.suffix == "":
        out = out.with_name(out.name + suffix)
    folder = out.parent
    _make_folder(folder, option, path)
    if out.is_dir():
        raise InputError(f"{option} {path}: {out} is a folder, expected a file")
    if out.exists() and not out.is_file():
        # /dev/null, a pipe: the file would be renamed over, not written into
        raise InputError(f"{option} {path}: {out} is not a regular file")
    target = out if out.exists() else folder
    if not os.access(target, os.W_OK):
        raise InputError(f"{option} {path}: {target} is not writable")
    _probe(folder, option, path)
    for source in inputs:
        if _same(out, Path(source)):
            raise InputError(f"{option} {path}: is the input {source}; it would be overwritten")
    return out


def output_folder(path: str | Path, option: str = "--out") -> Path:
    """An output folder, made if missing; refused when it is a file or not writable."""
    out = _path(path, option)
    if out.exists() and not out.is_dir():
        raise InputError(f"{option} {path}: is a file, expected a folder")
    _make_folder(out, option, path)
    if not os.access(out, os.W_OK):
        raise InputError(f"{option} {path}: the folder is not writable")
    _probe(out, option, path)
    return out


@contextlib.contextmanager
def new_folder(path: str | Path, option: str = "--out") -> Iterator[Path]:
    """:func:`output_folder` for the length of a command: the folders it made (the parents
    too) are removed again if the command fails before writing anything into them (a bad
    camera found once the scene is built), so a failed command leaves what it found."""
    target = _path(path, option)
    made = [p for p in (target, *target.parents) if not p.exists()]  # the leaf first
    folder = output_folder(path, option)
    try:
        yield folder
    except BaseException:
        for made_here in made:
            try:
                made_here.rmdir()  # only an empty folder goes
            except OSError:
                break
        raise


def _probe(folder: Path, option: str, path: str | Path) -> None:
    """Make and remove a file in ``folder``: what :func:`atomic` will do, tried before the
    work (permissions alone do not say it: /proc, a read-only mount, root)."""
    try:
        fd, tmp = tempfile.mkstemp(prefix=".fluidbench-probe.", dir=folder)
    except OSError as exc:
        raise InputError(f"{option} {path}: cannot create files in {folder} "
                         f"({exc.strerror or exc})") from exc
    os.close(fd)
    with contextlib.suppress(OSError):
        os.unlink(tmp)


def _path(path: str | Path, option: str) -> Path:
    text = str(path)
    if not text or "\x00" in text:
        raise InputError(f"{option} {text!r}: not a usable path")
    return Path(text)


def _make_folder(folder: Path, option: str, path: str | Path) -> None:
    for parent in (folder, *folder.parents):
        if parent.exists() and not parent.is_dir():
            raise InputError(f"{option} {path}: {parent} is a file, not a folder")
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InputError(f"{option} {path}: cannot create folder {folder} "
                         f"({exc.strerror})") from exc


@contextlib.contextmanager
def atomic(path: str | Path) -> Iterator[BinaryIO]:
    """Write ``path`` whole or not at all: the body writes a temporary file beside it, which
    replaces ``path`` when the body returns; on any error (a full disk: OSError becomes
    :class:`OutputError`) or interrupt the temporary file is removed and ``path`` is as it
    was."""
    target = Path(path)
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".part", dir=target.parent)
    except OSError as exc:
        raise OutputError(f"cannot write {target}: {exc.strerror or exc}") from exc
    done = False
    try:
        os.fchmod(fd, 0o666 & ~_UMASK)  # mkstemp makes 0600; a result is an ordinary file
        with os.fdopen(fd, "wb") as handle:
            yield handle
            handle.flush()
            os.fsync(handle.fileno())
        os.replace(tmp, target)
        done = True
    except OSError as exc:
        raise OutputError(f"cannot write {target}: {exc.strerror or exc}; "
                          "any earlier file there is kept") from exc
    finally:
        if not done:
            with contextlib.suppress(OSError):
                os.unlink(tmp)
    written.append(target)


def write_bytes(path: str | Path, data: bytes) -> None:
    with atomic(path) as handle:
        handle.write(data)


def write_text(path: str | Path, text: str) -> None:
    write_bytes(path, text.encode())
