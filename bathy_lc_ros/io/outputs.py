"""Output safety: every folder a command writes is staged, locked, and replaced only if this tool wrote it.

``StagedOutput(path, kind=...)`` checks before any work starts that ``path`` can be (re)placed, takes a lock,
and hands out ``work_path``, a temporary sibling to write into; ``commit()`` renames it into place (the old
output, verified to be ours, is removed only then), ``abort()`` removes it. So a crash or a concurrent run never
leaves a half-written output under the final name, and ``--overwrite`` never deletes anything a user put there.

Rules for an existing ``path`` (all refusals are :class:`OutputError`, a one-line user error):
- without ``overwrite``: refused;
- it must be a folder holding this tool's marker (:data:`MARKER`) of the same kind, and nothing the marker does
  not list (a user's file placed inside it is never deleted);
- it must not be, contain, or lie inside any input of the command.
Companions (sibling files such as a mission's ``BAG.mission.json``) follow the same rules: replaced only when
the existing folder's marker lists them.

``StagedFile`` is the same for a single-file output (a GeoTIFF and the PNG beside it): the marker is a hidden
sidecar (``.NAME.bathy_lc_output.json``) holding the SHA-256 of each file, so a file a user changed or put there
is never replaced.
"""
from __future__ import annotations

import errno
import fcntl
import json
import os
import re
import secrets
import shutil
import time
from pathlib import Path
from typing import Iterable, Sequence

MARKER = ".bathy_lc_output.json"
TOOL = "bathy-lc"


class OutputError(RuntimeError):
    """An output path cannot be written or replaced as asked; the message names the path and the reason."""


def _abs(p: str | Path) -> Path:
    return Path(os.path.abspath(os.path.expanduser(str(p))))


def _real(p: Path) -> Path:
    return Path(os.path.realpath(p))


def _is_within(inner: Path, outer: Path) -> bool:
    return inner == outer or outer in inner.parents


def read_marker(folder: Path) -> dict | None:
    """The marker of a folder this tool wrote, or None (no marker, unreadable, or not ours)."""
    try:
        data = json.loads((folder / MARKER).read_text())
    except (OSError, ValueError):
        return None
    return data if isinstance(data, dict) and data.get("tool") == TOOL else None


def _listing(folder: Path) -> set[str]:
    """Every file and folder below ``folder``, as POSIX paths relative to it (folders end in '/')."""
    out = set()
    for root, dirs, files in os.walk(folder):
        rel = Path(root).relative_to(folder)
        out.update(f"{(rel / d).as_posix()}/" for d in dirs)
        out.update((rel / f).as_posix() for f in files)
    return out


def check_replaceable(path: Path, kind: str, companions: Sequence[Path] = ()) -> None:
    """OutputError unless ``path`` is a folder this tool wrote as ``kind`` holding only what its marker lists."""
    if path.is_symlink() or not path.is_dir():
        raise OutputError(f"{path} exists and is not a folder this tool wrote; refusing to replace it "
                          f"(choose another output path or remove it yourself)")
    marker = read_marker(path)
    if marker is None:
        raise OutputError(f"{path} exists but holds no {TOOL} marker ({MARKER}): it was not written by this tool "
                          f"(or by a version before output markers); refusing to replace it")
    if marker.get("kind") != kind:
        raise OutputError(f"{path} was written by {TOOL} as a {marker.get('kind')!r}, not a {kind!r}; refusing "
                          f"to replace it")
    extra = sorted(_listing(path) - set(marker.get("files", [])) - {MARKER})
    if extra:
        shown = ", ".join(extra[:5]) + (f" and {len(extra) - 5} more" if len(extra) > 5 else "")
        raise OutputError(f"{path} holds files this tool did not write ({shown}); refusing to replace it")
    ours = set(marker.get("companions", []))
    for c in companions:
        if c.exists() and c.name not in ours:
            raise OutputError(f"{c} exists and was not written with {path}; refusing to replace it")


def check_not_input(path: Path, inputs: Iterable[str | Path], flag: str) -> None:
    out = _real(path)
    for inp in inputs:
        if inp is None:
            continue
        r = _real(_abs(inp))
        if _is_within(r, out):
            what = "is" if r == out else "contains"
            raise OutputError(f"{flag} {path} {what} the input {inp}; refusing to write there")
        if _is_within(out, r) and r.is_dir():
            raise OutputError(f"{flag} {path} lies inside the input {inp}; refusing to write there")


def check_disjoint(a: str | Path, flag_a: str, b: str | Path, flag_b: str) -> None:
    """Two outputs of one command may not be, contain or lie inside each other."""
    ra, rb = _real(_abs(a)), _real(_abs(b))
    if _is_within(ra, rb) or _is_within(rb, ra):
        raise OutputError(f"{flag_a} {a} and {flag_b} {b} overlap; give them separate paths")


class _Lock:
    """An exclusive, non-blocking flock on ``path`` (a sibling lock file, removed on release)."""

    def __init__(self, path: Path, target: Path):
        self.path, self.fd = path, None
        for _ in range(5):
            fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o644)
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError as exc:
                os.close(fd)
                if exc.errno in (errno.EWOULDBLOCK, errno.EAGAIN):
                    holder = _read_text(path)
                    raise OutputError(f"another {TOOL} run is writing {target} ({holder or 'lock ' + str(path)}); "
                                      f"wait for it or choose another output") from None
                raise
            try:  # the file may have been removed and re-created by a run that released it meanwhile
                same = os.fstat(fd).st_ino == os.stat(path).st_ino
            except FileNotFoundError:
                same = False
            if same:
                os.ftruncate(fd, 0)
                os.write(fd, f"pid {os.getpid()} since {time.strftime('%Y-%m-%d %H:%M:%S')}".encode())
                self.fd = fd
                return
            os.close(fd)
        raise OutputError(f"could not lock {path} (it keeps being replaced)")

    def release(self) -> None:
        if self.fd is None:
            return
        try:
            os.unlink(self.path)
        except FileNotFoundError:
            pass
        os.close(self.fd)  # closing drops the flock
        self.fd = None


def _read_text(p: Path) -> str:
    try:
        return p.read_text().strip()
    except OSError:
        return ""


class _Staged:
    """What both staged outputs share: ``stage`` (the hidden staging folder), ``_lock``, ``done``; the subclass
    writes ``commit``, which ends with :meth:`_finish`."""

    stage: Path
    _lock: _Lock
    done: bool

    def commit(self) -> Path:
        raise NotImplementedError

    def _finish(self) -> None:
        shutil.rmtree(self.stage, ignore_errors=True)
        self.done = True
        self._lock.release()

    def abort(self) -> None:
        if not self.done:
            self._finish()

    def __enter__(self):
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.commit()
        else:
            self.abort()


class StagedOutput(_Staged):
    """A folder output written into a temporary sibling and renamed into place by :meth:`commit`.

    ``kind``: what the folder is ('bag', 'report', ...), recorded in the marker. ``work_path`` has the final
    name inside a hidden staging folder beside ``path``; ``create``: make it now (reports; a bag writer creates
    it itself). ``companion_suffixes``: sibling files written with the folder (``path.name`` + suffix, staged
    at :meth:`companion_work_path`). ``inputs``: paths that must
    survive (the output may not be, contain or lie inside one). Use as a context manager: a clean exit
    commits, an exception aborts.
    """

    def __init__(self, path: str | Path, kind: str, *, overwrite: bool = False, inputs: Iterable = (),
                 create: bool = False, companion_suffixes: Sequence[str] = (), flag: str = "--output",
                 command: str = ""):
        self.path = _abs(path)
        self.kind, self.flag, self.command = kind, flag, command
        self.suffixes = tuple(companion_suffixes)
        self.companions = [self.path.parent / f"{self.path.name}{s}" for s in self.suffixes]
        self.overwrite = overwrite
        check_not_input(self.path, inputs, flag)
        parent = self.path.parent
        try:
            parent.mkdir(parents=True, exist_ok=True)
            self._lock = _Lock(parent / f".{self.path.name}.lock", self.path)
        except OutputError:
            raise
        except OSError as exc:
            raise OutputError(f"{flag} {path}: cannot write in {parent}: {exc.strerror or exc}") from None
        try:  # checked under the lock: a concurrent run cannot change the answer until we are done
            self._check_existing()
        except BaseException:
            self._lock.release()
            raise
        self.token = f"{os.getpid()}-{secrets.token_hex(3)}"
        self._clean_stale(parent)
        self.stage = parent / f".{self.path.name}.partial-{self.token}"  # holds the output under its final name
        self.work_path = self.stage / self.path.name
        self.done = False
        try:
            self.stage.mkdir()
            if create:
                self.work_path.mkdir()
        except OSError as exc:
            self._lock.release()
            raise OutputError(f"{flag} {path}: cannot write in {parent}: {exc.strerror or exc}") from None

    def _check_existing(self) -> None:
        if self.path.exists() or self.path.is_symlink():
            if not self.overwrite:
                raise OutputError(f"{self.flag} {self.path} already exists (--overwrite replaces an output this "
                                  f"tool wrote, nothing else)")
            check_replaceable(self.path, self.kind, self.companions)
        else:
            for c in self.companions:
                if c.exists():
                    raise OutputError(f"{c} exists and was not written with {self.path}; refusing to replace it")

    def _clean_stale(self, parent: Path) -> None:
        """Tidy up after earlier runs that died (we hold the lock: nobody else is writing these names): remove
        their partial outputs; an old output caught mid-replacement goes back under its name if that is free."""
        stem = re.escape(f".{self.path.name}.")
        partial = re.compile(stem + r"partial-\d+-[0-9a-f]{6}$")
        old = re.compile(stem + r"old-\d+-[0-9a-f]{6}$")
        for p in sorted(parent.iterdir()):
            if p.is_symlink() or not p.is_dir():
                continue
            if partial.match(p.name):
                shutil.rmtree(p, ignore_errors=True)
            elif old.match(p.name) and read_marker(p) is not None:
                if not self.path.exists():
                    os.rename(p, self.path)
                else:
                    shutil.rmtree(p, ignore_errors=True)

    def companion_work_path(self, suffix: str) -> Path:
        return self.stage / f"{self.path.name}{suffix}"

    def commit(self) -> Path:
        """Mark the staged folder as ours and rename it (and its companions) into place; returns ``path``."""
        if self.done:
            return self.path
        if not self.work_path.is_dir():
            raise OutputError(f"{self.flag} {self.path}: nothing was written")
        files = sorted(_listing(self.work_path) - {MARKER})
        companions = [c.name for c, s in zip(self.companions, self.suffixes) if self.companion_work_path(s).exists()]
        marker = {"tool": TOOL, "kind": self.kind, "command": self.command, "created": time.strftime(
            "%Y-%m-%dT%H:%M:%S%z"), "files": files, "companions": companions}
        try:
            (self.work_path / MARKER).write_text(json.dumps(marker, indent=1) + "\n")
            old = None
            if self.path.exists() or self.path.is_symlink():
                self._check_existing()  # still ours (something other than a bathy-lc run may have written it)
                old = self.path.parent / f".{self.path.name}.old-{self.token}"
                os.rename(self.path, old)
            os.rename(self.work_path, self.path)
            for c, s in zip(self.companions, self.suffixes):
                staged = self.companion_work_path(s)
                if staged.exists():
                    os.replace(staged, c)
                elif old is not None and c.exists():
                    c.unlink()  # listed by the old output's marker: it belonged to the output being replaced
        except OSError as exc:
            kept = self.work_path if self.work_path.exists() else self.path
            raise OutputError(f"{self.flag} {self.path}: could not move the finished output into place "
                              f"({exc.strerror or exc}); it is in {kept}") from None
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
        self._finish()
        return self.path


def check_writable_dir(path: str | Path, flag: str) -> Path:
    """For outputs written in place (a training run folder): create it if needed and probe that it is writable."""
    p = _abs(path)
    if p.exists() and not p.is_dir():
        raise OutputError(f"{flag} {path} exists and is not a folder")
    try:
        p.mkdir(parents=True, exist_ok=True)
        probe = p / f".write-probe-{os.getpid()}"
        probe.write_text("")
        probe.unlink()
    except OSError as exc:
        raise OutputError(f"{flag} {path}: cannot write there: {exc.strerror or exc}") from None
    return p



# ------------------------------------------------------------------------------------------------- single files
def file_marker_path(path: Path) -> Path:
    """The hidden sidecar marking a file this tool wrote: ``.NAME`` + :data:`MARKER` beside it."""
    return path.parent / f".{path.name}{MARKER}"


def _sha256(path: Path) -> str:
    import hashlib

    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def read_file_marker(path: Path) -> dict | None:
    """The sidecar marker of a file this tool wrote, or None (no marker, unreadable, or not ours)."""
    try:
        data = json.loads(file_marker_path(path).read_text())
    except (OSError, ValueError):
        return None
    return data if isinstance(data, dict) and data.get("tool") == TOOL and isinstance(data.get("files"), dict) \
        else None


def check_replaceable_file(path: Path, kind: str, companions: Sequence[Path] = ()) -> None:
    """OutputError unless ``path`` is a regular file this tool wrote as ``kind`` and unchanged since (its sidecar
    marker holds its SHA-256), and every existing companion was written with it, unchanged too."""
    if path.is_symlink() or not path.is_file():
        raise OutputError(f"{path} exists and is not a file this tool wrote; refusing to replace it (choose another "
                          f"output path or remove it yourself)")
    marker = read_file_marker(path)
    if marker is None:
        raise OutputError(f"{path} exists but has no {TOOL} marker ({file_marker_path(path).name}): it was not "
                          f"written by this tool; refusing to replace it")
    if marker.get("kind") != kind:
        raise OutputError(f"{path} was written by {TOOL} as a {marker.get('kind')!r}, not a {kind!r}; refusing to "
                          f"replace it")
    for f in (path, *companions):
        if not (f.exists() or f.is_symlink()):
            continue
        accepted = marker["files"].get(f.name)
        accepted = [accepted] if isinstance(accepted, str) else list(accepted or [])
        if f.is_symlink() or not f.is_file() or _sha256(f) not in accepted:
            why = "was not written with" if not accepted else "was changed since this tool wrote"
            raise OutputError(f"{f} {why} {path.name if f != path else 'it'}; refusing to replace it")


class StagedFile(_Staged):
    """A single-file output (+ companion files beside it, e.g. a PNG next to a GeoTIFF) with the rules of
    :class:`StagedOutput`: checked and locked before any work, written under a hidden staging folder beside it
    (``work_path``, :meth:`companion_work_path`), renamed into place by :meth:`commit`, removed by :meth:`abort`.

    An existing file is replaced only with ``overwrite`` and only if this tool wrote it and nobody changed it
    since: a hidden sidecar (``.NAME.bathy_lc_output.json``) records the SHA-256 of the file and its
    companions; the output may not be, contain or lie inside an input.
    """

    def __init__(self, path: str | Path, kind: str, *, overwrite: bool = False, inputs: Iterable = (),
                 companions: Sequence[str | Path] = (), flag: str = "--output", command: str = ""):
        self.path = _abs(path)
        self.kind, self.flag, self.command, self.overwrite = kind, flag, command, overwrite
        self.companions = [_abs(c) for c in companions]
        names = [self.path.name, *(c.name for c in self.companions)]
        if any(c.parent != self.path.parent for c in self.companions) or len(set(names)) != len(names):
            raise ValueError("companions must be distinct files in the output's folder")
        if self.path.name.startswith(".") and self.path.name.endswith(MARKER):
            raise OutputError(f"{flag} {path}: that name is reserved for {TOOL}'s markers")
        inputs = list(inputs)
        for f in (self.path, *self.companions):
            check_not_input(f, inputs, flag)
        parent = self.path.parent
        try:
            parent.mkdir(parents=True, exist_ok=True)
            self._lock = _Lock(parent / f".{self.path.name}.lock", self.path)
        except OutputError:
            raise
        except OSError as exc:
            raise OutputError(f"{flag} {path}: cannot write in {parent}: {exc.strerror or exc}") from None
        try:
            self._check_existing()
            self.token = f"{os.getpid()}-{secrets.token_hex(3)}"
            stem = re.escape(f".{self.path.name}.")
            stale = re.compile(stem + r"partial-\d+-[0-9a-f]{6}$")
            for p in sorted(parent.iterdir()):  # partial outputs of runs that died (we hold the lock)
                if stale.match(p.name) and p.is_dir() and not p.is_symlink():
                    shutil.rmtree(p, ignore_errors=True)
            self.stage = parent / f".{self.path.name}.partial-{self.token}"
            self.stage.mkdir()
        except OutputError:
            self._lock.release()
            raise
        except OSError as exc:
            self._lock.release()
            raise OutputError(f"{flag} {path}: cannot write in {parent}: {exc.strerror or exc}") from None
        self.work_path = self.stage / self.path.name
        self.done = False

    def _check_existing(self) -> None:
        if self.path.exists() or self.path.is_symlink():
            if not self.overwrite:
                raise OutputError(f"{self.flag} {self.path} already exists (--overwrite replaces a file this tool "
                                  f"wrote, nothing else)")
            check_replaceable_file(self.path, self.kind, self.companions)
        else:
            for c in self.companions:
                if c.exists() or c.is_symlink():
                    raise OutputError(f"{c} exists and was not written with {self.path}; refusing to replace it")

    def companion_work_path(self, companion: str | Path) -> Path:
        c = _abs(companion)
        if c not in self.companions:
            raise ValueError(f"{companion} is not a companion of {self.path}")
        return self.stage / c.name

    def _write_marker(self, files: dict) -> None:
        marker = {"tool": TOOL, "kind": self.kind, "command": self.command,
                  "created": time.strftime("%Y-%m-%dT%H:%M:%S%z"), "files": files}
        tmp = self.stage / "marker.json"
        tmp.write_text(json.dumps(marker, indent=1) + "\n")
        os.replace(tmp, file_marker_path(self.path))

    def commit(self) -> Path:
        """Record the files' hashes and rename them into place (the marker accepts the old and the new contents
        while they are swapped, so a crash in between never locks the output); returns ``path``."""
        if self.done:
            return self.path
        if not self.work_path.is_file():
            raise OutputError(f"{self.flag} {self.path}: nothing was written")
        staged = [(self.work_path, self.path)] + [(self.stage / c.name, c) for c in self.companions]
        new = {dst.name: _sha256(src) for src, dst in staged if src.is_file()}
        try:
            replacing = self.path.exists() or self.path.is_symlink()
            if replacing:
                self._check_existing()  # still ours and unchanged
                old = read_file_marker(self.path)["files"]
                both = {}
                for name in set(old) | set(new):
                    o = old.get(name, [])
                    both[name] = sorted({*([o] if isinstance(o, str) else o), *([new[name]] if name in new else [])})
                self._write_marker(both)
            else:
                self._write_marker(new)
            for src, dst in staged:
                if src.is_file():
                    os.replace(src, dst)
                elif replacing and dst.exists():
                    dst.unlink()  # a companion of the output being replaced that this run did not write
            if replacing:
                self._write_marker(new)
        except OSError as exc:
            raise OutputError(f"{self.flag} {self.path}: could not move the finished output into place "
                              f"({exc.strerror or exc}); it is in {self.stage}") from None
        self._finish()
        return self.path

__all__ = ["MARKER", "OutputError", "StagedFile", "StagedOutput", "check_disjoint", "check_not_input", "check_replaceable",
           "check_replaceable_file", "check_writable_dir", "file_marker_path", "read_file_marker", "read_marker"]
