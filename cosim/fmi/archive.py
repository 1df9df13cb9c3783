"""Safe handling of FMU and SSP archives (zip files), and the per-user FMU cache.

* Names: an archive whose entries would land outside the extraction folder
  (absolute paths, ``..``: "zip-slip") is refused, and so is an FMU without
  modelDescription.xml.
* Sizes: every member is inflated in blocks of :data:`BLOCK_BYTES` and counted
  while it inflates; a member larger than its limit (:data:`MAX_MEMBER_BYTES`
  for a file extracted to disk, :data:`MAX_XML_BYTES` for a description read
  into memory: modelDescription.xml, SystemStructure.ssd, a .ssv) or an archive
  whose members add up to more than :data:`MAX_TOTAL_BYTES` is refused as soon
  as the limit is passed, never after (a zip bomb cannot fill the memory or
  the disk).  The sizes the zip headers declare are checked first, then the
  bytes actually inflated (a header may lie).
* Cache: :func:`extracted_fmu` extracts each FMU once per content digest
  (SHA-256 of the .fmu file) into :func:`cache_root` ``/fmu-v1/<digest>``: into a
  private temporary folder first, renamed into place in one step, so concurrent
  runs never see a half-extracted FMU (the loser of a race drops its copy).
  A run leaves nothing behind in the temporary folder of the system; a
  temporary folder of a killed extraction is removed by the next extraction or
  by ``ftcekf clean`` (:func:`clean_cache`).  The cache keeps the
  :data:`MAX_CACHE_ENTRIES` most recently used entries of each kind.
"""
from __future__ import annotations

import errno
import hashlib
import io
import os
import shutil
import stat
import tempfile
import zipfile
from contextlib import contextmanager
from pathlib import Path, PurePosixPath
from typing import Callable, Optional

#: Largest member extracted to disk [bytes] (the FMUs here hold members < 1 MB).
MAX_MEMBER_BYTES = 256 * 2**20
#: Largest description read into memory [bytes] (modelDescription.xml ~25 kB, SSD ~40 kB).
MAX_XML_BYTES = 16 * 2**20
#: Largest total of all members of one archive, inflated [bytes].
MAX_TOTAL_BYTES = 1024 * 2**20
#: Most members in one archive.
MAX_MEMBERS = 10_000
#: Inflation block [bytes]: the most an oversized member inflates beyond its limit.
BLOCK_BYTES = 1 * 2**20

CACHE_ENV = "FTCEKF_CACHE_DIR"
#: Entries kept per kind of cache entry (extracted FMUs, .ssp contents): the least
#: recently used go when a new one is made (every rebuild of an FMU is a new digest).
MAX_CACHE_ENTRIES = 16
_FMU_CACHE = "fmu-v1"
_TMP_PREFIX = ".tmp-"


class ArchiveError(ValueError):
    """An archive is missing, not a zip file, unsafe, too large or incomplete."""


def _mib(n: int) -> str:
    return f"{n / 2**20:g} MiB"


def _check_members(zf: zipfile.ZipFile, where: str, member_limit: Optional[int] = None) -> None:
    """Names (zip-slip) and declared sizes of every member, before anything inflates."""
    member_limit = MAX_MEMBER_BYTES if member_limit is None else member_limit
    infos = zf.infolist()
    if len(infos) > MAX_MEMBERS:
        raise ArchiveError(f"{where}: {len(infos)} members, more than the limit of {MAX_MEMBERS} (refused)")
    total = 0
    for info in infos:
        name = info.filename
        p = PurePosixPath(name.replace("\\", "/"))
        if p.is_absolute() or name.startswith(("/", "\\")) or ".." in p.parts or (
                len(name) > 1 and name[1] == ":"):
            raise ArchiveError(f"{where}: entry {name!r} escapes the extraction folder (refused)")
        if info.file_size > member_limit:
            raise ArchiveError(f"{where}: member {name} inflates to {_mib(info.file_size)}, more than the "
                               f"limit of {_mib(member_limit)} per member (refused)")
        total += info.file_size
    if total > MAX_TOTAL_BYTES:
        raise ArchiveError(f"{where}: members inflate to {_mib(total)} in all, more than the limit of "
                           f"{_mib(MAX_TOTAL_BYTES)} per archive (refused)")


class _Budget:
    """Bytes inflated so far, per member and per archive, checked block by block."""

    def __init__(self, where: str):
        self.where = where
        self.total = 0

    def copy(self, zf: zipfile.ZipFile, info: zipfile.ZipInfo, write: Callable[[bytes], object],
             limit: int) -> int:
        n = 0
        with zf.open(info) as src:
            while True:
                block = src.read(BLOCK_BYTES)
                if not block:
                    return n
                n += len(block)
                self.total += len(block)
                if n > limit:
                    raise ArchiveError(f"{self.where}: member {info.filename} inflates to more than the "
                                       f"limit of {_mib(limit)} per member (refused)")
                if self.total > MAX_TOTAL_BYTES:
                    raise ArchiveError(f"{self.where}: members inflate to more than the limit of "
                                       f"{_mib(MAX_TOTAL_BYTES)} per archive (refused)")
                write(block)


@contextmanager
def _open_zip(path: Path, missing_hint: str = ""):
    try:
        with zipfile.ZipFile(path) as zf:
            yield zf
    except zipfile.BadZipFile as exc:
        raise ArchiveError(f"{path}: not a zip archive ({exc})") from exc
    except FileNotFoundError:
        raise ArchiveError(f"{path}: no such file{missing_hint}") from None
    except zipfile.LargeZipFile as exc:  # pragma: no cover - zip64 disabled nowhere here
        raise ArchiveError(f"{path}: {exc}") from exc


def _checked_member(zf: zipfile.ZipFile, path: Path, member: str) -> zipfile.ZipInfo:
    """The entry of ``member`` after the archive-wide safety checks."""
    _check_members(zf, str(path))
    try:
        return zf.getinfo(member)
    except KeyError:
        raise ArchiveError(f"{path}: archive has no {member}") from None


def read_member(path: Path, member: str, limit: int = MAX_XML_BYTES) -> bytes:
    """One member of a zip archive, after the safety checks, inflated into memory
    up to ``limit`` bytes (refused beyond)."""
    path = Path(path)
    with _open_zip(path) as zf:
        info = _checked_member(zf, path, member)
        if info.file_size > limit:
            raise ArchiveError(f"{path}: member {member} inflates to {_mib(info.file_size)}, more than the "
                               f"limit of {_mib(limit)} for it (refused)")
        buf = io.BytesIO()
        _Budget(str(path)).copy(zf, info, buf.write, limit)
        return buf.getvalue()


def copy_member(path: Path, member: str, dest: Path) -> Path:
    """One member of a zip archive written to the file ``dest`` (limits as for extraction)."""
    path = Path(path)
    with _open_zip(path) as zf:
        info = _checked_member(zf, path, member)
        with open(dest, "wb") as f:
            _Budget(str(path)).copy(zf, info, f.write, MAX_MEMBER_BYTES)
    return Path(dest)


def extract_fmu(path: Path, dest: Path) -> Path:
    """Extract an FMU into ``dest`` (must be empty or absent) after the checks;
    each member is counted against the limits while it inflates."""
    path = Path(path)
    dest = Path(dest)
    with _open_zip(path, " (run `ftcekf build`?)") as zf:
        _check_members(zf, str(path))
        if "modelDescription.xml" not in zf.namelist():
            raise ArchiveError(f"{path}: not an FMU, it has no modelDescription.xml")
        budget = _Budget(str(path))
        md = zf.getinfo("modelDescription.xml")
        if md.file_size > MAX_XML_BYTES:
            raise ArchiveError(f"{path}: member modelDescription.xml inflates to {_mib(md.file_size)}, more "
                               f"than the limit of {_mib(MAX_XML_BYTES)} for it (refused)")
        dest.mkdir(parents=True, exist_ok=True)
        for info in zf.infolist():
            parts = [p for p in PurePosixPath(info.filename.replace("\\", "/")).parts if p not in ("", ".")]
            if not parts:
                continue
            target = dest.joinpath(*parts)
            if info.is_dir():
                target.mkdir(parents=True, exist_ok=True)
                continue
            target.parent.mkdir(parents=True, exist_ok=True)
            limit = MAX_XML_BYTES if info.filename == "modelDescription.xml" else MAX_MEMBER_BYTES
            with open(target, "wb") as f:
                budget.copy(zf, info, f.write, limit)
    return dest


# ------------------------------------------------------------------ the per-user cache
def cache_root() -> Path:
    """The per-user cache folder: $FTCEKF_CACHE_DIR, else $XDG_CACHE_HOME/ftcekf, else
    ~/.cache/ftcekf (created mode 0700; it must belong to this user)."""
    env = os.environ.get(CACHE_ENV)
    if env:
        root = Path(env)
    else:
        base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
        root = Path(base) / "ftcekf"
    try:
        root.mkdir(parents=True, exist_ok=True, mode=0o700)
        st = root.stat()
    except OSError as exc:
        raise ArchiveError(f"FMU cache {root}: cannot create it ({exc.strerror}); set {CACHE_ENV} "
                           "to a writable folder") from None
    if hasattr(os, "getuid") and st.st_uid != os.getuid():
        raise ArchiveError(f"FMU cache {root}: belongs to another user (uid {st.st_uid}); set {CACHE_ENV}")
    if not stat.S_ISDIR(st.st_mode):
        raise ArchiveError(f"FMU cache {root}: not a folder")
    return root


def file_digest(path: Path) -> str:
    """SHA-256 of a file's bytes (hex)."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(BLOCK_BYTES), b""):
            h.update(block)
    return h.hexdigest()


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # pragma: no cover - someone else's pid
        return True
    return True


def _sweep_stale(folder: Path) -> None:
    """Remove the temporary folders of extractions whose process is gone."""
    try:
        entries = list(folder.iterdir())
    except OSError:
        return
    for p in entries:
        if not p.name.startswith(_TMP_PREFIX):
            continue
        try:
            pid = int(p.name[len(_TMP_PREFIX):].split("-", 1)[0])
        except ValueError:
            continue
        if pid != os.getpid() and not _pid_alive(pid):
            shutil.rmtree(p, ignore_errors=True)


def _evict(folder: Path, keep: int) -> None:
    """Remove all but the ``keep`` most recently used entries (renamed aside first,
    so a concurrent reader sees a whole folder or none)."""
    try:
        entries = [p for p in folder.iterdir() if not p.name.startswith(_TMP_PREFIX)]
    except OSError:
        return
    if len(entries) <= keep:
        return
    entries.sort(key=lambda p: p.stat().st_mtime if p.exists() else 0.0)
    for p in entries[:len(entries) - keep]:
        doomed = folder / f"{_TMP_PREFIX}{os.getpid()}-evict-{p.name}"
        try:
            os.rename(p, doomed)
        except OSError:
            continue
        shutil.rmtree(doomed, ignore_errors=True)


def cached_folder(kind: str, digest: str, fill: Callable[[Path], None]) -> Path:
    """``cache_root()/kind/digest``, made once by ``fill(folder)``: filled in a
    private temporary folder and renamed into place in one step (atomic on one
    file system), so a folder that exists is complete.  If another process
    renamed its copy first, ours is dropped and theirs used."""
    parent = cache_root() / kind
    parent.mkdir(parents=True, exist_ok=True, mode=0o700)
    final = parent / digest
    if final.is_dir():
        try:
            os.utime(final)              # most recently used: kept by _evict
        except OSError:
            pass
        return final
    _sweep_stale(parent)
    _evict(parent, keep=MAX_CACHE_ENTRIES - 1)
    tmp = Path(tempfile.mkdtemp(prefix=f"{_TMP_PREFIX}{os.getpid()}-", dir=parent))
    try:
        fill(tmp)
        try:
            os.rename(tmp, final)
        except OSError as exc:
            if exc.errno not in (errno.EEXIST, errno.ENOTEMPTY) or not final.is_dir():
                raise
            shutil.rmtree(tmp, ignore_errors=True)     # another run was first: use its copy
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return final


def extracted_fmu(path: Path) -> Path:
    """The extracted folder of the FMU ``path`` in the cache (extracted on first use,
    after the checks of :func:`extract_fmu`)."""
    path = Path(path)
    try:
        digest = file_digest(path)
    except FileNotFoundError:
        raise ArchiveError(f"{path}: no such file (run `ftcekf build`?)") from None
    except IsADirectoryError:
        raise ArchiveError(f"{path}: is a folder, not an FMU archive") from None
    return cached_folder(_FMU_CACHE, digest, lambda d: _compiled(extract_fmu(path, d)))


def _compiled(folder: Path) -> Path:
    """Byte-compile the Python sources a pythonfmu FMU carries in resources/ (the
    slave imports them at every fmi2Instantiate; a fresh folder per run, or
    PYTHONDONTWRITEBYTECODE, meant compiling them every time).  Done once, in
    the temporary folder, before the rename into the cache."""
    res = folder / "resources"
    if (res / "slavemodule.txt").is_file():
        import compileall
        compileall.compile_dir(str(res), quiet=2, workers=1)
    return folder


def cache_size(root: Optional[Path] = None) -> tuple[int, int]:
    """(entries, bytes) in the cache."""
    root = cache_root() if root is None else root
    n = size = 0
    for kind in root.iterdir() if root.is_dir() else ():
        for entry in kind.iterdir() if kind.is_dir() else ():
            n += 1
            for dirpath, _, files in os.walk(entry):
                for f in files:
                    try:
                        size += os.lstat(os.path.join(dirpath, f)).st_size
                    except OSError:
                        pass
    return n, size


def clean_cache() -> tuple[Path, int, int]:
    """Empty the cache; returns (cache folder, entries removed, bytes freed).
    Each entry is first renamed aside (so a concurrent run either sees the
    whole folder or none), then removed."""
    root = cache_root()
    n, size = cache_size(root)
    for kind in list(root.iterdir()):
        if not kind.is_dir():
            kind.unlink(missing_ok=True)
            continue
        for entry in list(kind.iterdir()):
            doomed = kind / f"{_TMP_PREFIX}{os.getpid()}-clean-{entry.name}"
            try:
                os.rename(entry, doomed)
            except OSError:
                continue
            shutil.rmtree(doomed, ignore_errors=True)
    return root, n, size


@contextmanager
def temporary_folder(prefix: str = "ftcekf_"):
    d = tempfile.mkdtemp(prefix=prefix)
    try:
        yield Path(d)
    finally:
        shutil.rmtree(d, ignore_errors=True)


def fsync_folder(folder: Path) -> None:
    """Make a rename in ``folder`` durable (no-op where folders cannot be opened)."""
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:  # pragma: no cover - e.g. Windows
        return
    try:
        os.fsync(fd)
    except OSError:  # pragma: no cover
        pass
    finally:
        os.close(fd)


class OutputPathError(OSError, ValueError):
    """A file cannot be written where it was asked for (bad input, exit code 2); the message
    names that file and its folder, never the temporary file the write goes through.  Still an
    OSError (with the cause's errno and strerror) for the callers that handle a full disk."""

    def __init__(self, message: str, cause: OSError | None = None):
        super().__init__(getattr(cause, "errno", None), getattr(cause, "strerror", None))
        self.message = message

    def __str__(self) -> str:
        return self.message


def _umask() -> int:
    """The process's umask, read without changing it where the system tells it (Linux)."""
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError):  # pragma: no cover - not Linux
        pass
    m = os.umask(0o022)  # pragma: no cover
    os.umask(m)          # pragma: no cover
    return m             # pragma: no cover


def _why_not(folder: Path, exc: OSError) -> str:
    """Why ``folder`` cannot take a file, for a message: a path part that is a file, else the
    system's reason."""
    for part in [folder, *folder.parents]:
        if part.exists():
            if not part.is_dir():
                return f"{part} is a file, not a folder"
            break
    return exc.strerror or str(exc)


def check_writable_file(path: Path, what: str = "--out") -> Path:
    """OutputPathError unless ``path`` can be written: its folder exists or can be created and
    takes a new file, and ``path`` is not a folder.  For commands that compute before they
    write (``calibrate``): check first.  Creates the folder, nothing else."""
    path = Path(path)
    if path.is_dir():
        raise OutputPathError(f"{what} {path}: is a folder, not a file")
    folder = path.parent
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OutputPathError(f"{what} {path}: cannot create its folder {folder} "
                              f"({_why_not(folder, exc)})", exc) from None
    probe = folder / f".ftcekf-probe-{os.getpid()}"
    try:
        fd = os.open(probe, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
        os.close(fd)
        os.unlink(probe)
    except OSError as exc:
        raise OutputPathError(f"{what} {path}: cannot write in {folder} ({exc.strerror or exc})", exc) from None
    return path


def atomic_write_bytes(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` so that an interrupted write never leaves a
    truncated file in place of a good one (temp file + fsync + rename).

    The file gets the mode a plain ``open(path, "w")`` would give it (0o666 less the
    umask), not mkstemp's 0o600.  A folder that cannot be created or written is an
    :class:`OutputPathError` naming ``path`` (not the temporary file)."""
    path = Path(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    except OSError as exc:
        raise OutputPathError(f"{path}: cannot write there ({_why_not(path.parent, exc)})", exc) from None
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fchmod(f.fileno(), 0o666 & ~_umask())
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException as exc:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        if isinstance(exc, OSError):
            raise OutputPathError(f"{path}: cannot write it ({exc.strerror or exc})", exc) from None
        raise
