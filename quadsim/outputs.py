"""Output files: never overwritten silently, checked before any work, written whole or not at all.

A run's outputs are chosen before it flies (:func:`claim`): a path the user named that already
exists is refused unless ``force`` is given; a default name that is taken gets the next free
numbered name instead (``NAME-2``, ``NAME-3``, ...), so ``quadsim fly`` run twice keeps both
flights. Files that are only useful whole (videos) are written under a temporary name and moved
into place at the end (:func:`replaced_atomically`), so an interrupted render leaves nothing.
"""

from __future__ import annotations

import contextlib
import itertools
import os
import tempfile
from pathlib import Path
from typing import Iterator, Sequence

from quadsim.errors import QuadsimError


class OutputError(QuadsimError):
    """An output path that cannot or may not be written."""


def check_writable(folder: Path, *, option: str) -> None:
    """Prove a file can be written in ``folder`` (OutputError if not), creating nothing.

    A folder that does not exist yet is judged by its nearest existing parent, where it would be
    created; the output's writer creates it when it really writes.
    """
    folder = Path(folder)
    existing = next((p for p in (folder, *folder.parents) if p.exists()), Path("."))
    if not existing.is_dir():
        raise OutputError(f"cannot write into {folder}: {existing} is a file, not a folder; choose another {option}")
    try:
        with tempfile.NamedTemporaryFile(dir=existing, prefix=".quadsim-probe-"):
            pass
    except OSError as exc:
        reason = exc.strerror or str(exc)
        raise OutputError(f"cannot write into {folder}: {reason}; choose another {option}") from exc


def claim(paths: Sequence[Path], *, explicit: bool | Sequence[bool], force: bool, option: str) -> list[Path]:
    """The paths to write a set of related outputs to (a log and its video), checked up front.

    Args:
        paths: the wanted paths; numbered alternatives keep their suffixes.
        explicit: whether the user named each path (one bool for all, or one per path). A named
            path that exists is an error unless ``force``; default paths that are taken are all
            numbered together (NAME-2.mcap with NAME-2.mp4).
        force: overwrite existing files: the named ones, or the defaults when none is named (a
            default beside a named path is still numbered: the user never chose to lose it).
        option: the option(s) that name them, for the error message (e.g. ``"--log"``).

    Raises:
        OutputError: a named path exists (and not ``force``), two outputs share a path, a path is
            a folder, or a folder is not writable.
    """
    paths = [Path(p) for p in paths]
    named = [explicit] * len(paths) if isinstance(explicit, bool) else list(explicit)
    if len({p.resolve() for p in paths}) < len(paths):
        raise OutputError(f"two outputs would be written to the same file ({', '.join(map(str, paths))}); "
                          f"give them different names with {option}")
    for folder in dict.fromkeys(p.parent for p in paths):
        check_writable(folder, option=option)
    for p, by_user in zip(paths, named):
        if p.is_dir():
            raise OutputError(f"{p} is a folder; give {option} a file name")
        if by_user and p.exists() and not force:
            raise OutputError(f"{p} already exists; pass --force to overwrite it or choose another {option}")
    if (force and not any(named)) or not any(p.exists() for p, by_user in zip(paths, named) if not by_user):
        return paths
    for n in itertools.count(2):
        numbered = [p if by_user else p.with_name(f"{p.stem}-{n}{p.suffix}") for p, by_user in zip(paths, named)]
        if not any(p.exists() for p, by_user in zip(numbered, named) if not by_user):
            return numbered
    raise AssertionError("unreachable")  # pragma: no cover


def check_suffix(path: Path, suffixes: Sequence[str], *, option: str) -> None:
    """OutputError unless ``path`` ends in one of ``suffixes`` (the writer picks its format by it)."""
    if Path(path).suffix.lower() not in suffixes:
        raise OutputError(f"{option} {path}: the file name must end in {' or '.join(suffixes)}")


@contextlib.contextmanager
def replaced_atomically(path: Path) -> Iterator[Path]:
    """Yield a temporary path next to ``path`` (same suffix); on success it replaces ``path``.

    On any exception (Ctrl-C included) the temporary file is removed and ``path`` is untouched.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, name = tempfile.mkstemp(dir=path.parent, prefix=f".{path.stem}.", suffix=f".partial{path.suffix}")
    os.close(fd)
    partial = Path(name)
    try:
        yield partial
        # mkstemp's file is private (0600); give the result the mode a plain open() would, or
        # keep the mode of the file it replaces.
        mode = path.stat().st_mode & 0o777 if path.exists() else 0o666 & ~_UMASK
        os.chmod(partial, mode)
        os.replace(partial, path)
    finally:
        partial.unlink(missing_ok=True)


def _read_umask() -> int:
    mask = os.umask(0)  # the only way to read it; done once, at import, before any threads write
    os.umask(mask)
    return mask


_UMASK = _read_umask()
