"""Result files (results.csv, summary.json) and the paper's metrics.

results.csv: time first [s], then one column per recorded variable named
``Instance.variable`` (units in the FMUs' model descriptions and in
summary.json["units"]).

Streaming (a flight of any length in constant memory): :class:`CsvChunkWriter`
appends rows to the file as the master hands them over, chunk by chunk, with
the very bytes :func:`format_csv` gives for the whole table at once; each
chunk is written and fsync'ed when it arrives.  :class:`SummaryStream`
accumulates the metrics of :func:`summarize` from the rows as written (each
chunk's text parsed back) and gives the same numbers: the RMSE windows end at
60 s, so their rows are kept (at most 6,001 at 10 ms); the detection is the
first flagged row; maxima and the last row are running values; the position
RMS from 10 s uses an exact sum (:class:`ExactSum`, equal to :func:`math.fsum`
in :func:`position_rms_m`).

Metrics are always computed from the table as written to results.csv (the
report recomputes them from the file and must find the same numbers).

Output folder protocol (:mod:`cosim.flight.runner`): rows go to
``results.partial.csv`` while flying; at the end summary.json is written
(atomically, naming results.csv with its byte and row counts) and then
results.partial.csv is renamed to results.csv: results.csv exists only next to
the complete summary.json that describes it (:func:`check_pair`).
"""
from __future__ import annotations

import contextlib
import errno
import io
import json
import math
import os
import shutil
from pathlib import Path
from typing import Optional

import numpy as np

from cosim.fmi.archive import atomic_write_bytes
from estimator_fmu.config import MONITORED_SENSORS

CSV_FORMAT = "%.10g"
RESULTS_NAME = "results.csv"
PARTIAL_NAME = "results.partial.csv"
SUMMARY_NAME = "summary.json"
#: Most steps a results.csv can hold: its time column (10 significant digits)
#: tells t = k*h from (k+1)*h apart for every k up to 1e9 steps.
MAX_STEPS = 10**9
#: Most characters one value takes in results.csv ("-1.234567891e+308") plus its separator.
MAX_VALUE_BYTES = 18


class OutputError(ValueError):
    """The output folder cannot take the results (exit code 2, before flying)."""

#: Table 5 windows (s): (label, start, end, start included)
WINDOWS = (
    ("[0,30]", 0.0, 30.0, True),
    ("]30,45]", 30.0, 45.0, False),
    ("]30,60]", 30.0, 60.0, False),
    ("[3,30]", 3.0, 30.0, True),
)
ANGLES = (("roll", "phi"), ("pitch", "theta"), ("yaw", "psi"))


def format_csv(columns: list[str], data: np.ndarray) -> bytes:
    buf = io.StringIO()
    np.savetxt(buf, data, fmt=CSV_FORMAT, delimiter=",", header=",".join(columns), comments="")
    return buf.getvalue().encode("ascii")


def write_csv(path: Path, columns: list[str], data: np.ndarray) -> bytes:
    raw = format_csv(columns, data)
    atomic_write_bytes(path, raw)
    return raw


class CsvChunkWriter:
    """A CSV file written row block by row block, byte for byte what
    :func:`format_csv` (``np.savetxt``) gives for all the rows at once.

    The file is created exclusively (it must not exist) and locked (a shared
    ``flock``, so a second run can tell a live file from a left-over one).
    Each block is written with one ``os.write`` loop and then fsync'ed
    (``fsync=True``), so a SIGKILL or a power loss costs at most the block
    being written.  If a write fails (disk full), the file is cut back to its
    last whole block and the error re-raised: the file always ends with a
    complete row.  :meth:`write` returns the block as written (its text
    parsed back, ``parse=True``), for metrics "as in the file"."""

    def __init__(self, path: Path, columns, fmt: str = CSV_FORMAT, fsync: bool = True,
                 parse: bool = False, fd: Optional[int] = None):
        self.path = Path(path)
        self.n_cols = len(columns)
        self._row_fmt = ",".join([fmt] * self.n_cols) + "\n"
        self._fsync = fsync
        self._parse = parse
        self.rows = 0
        self.bytes = 0
        if fd is not None:            # created and headed by the flight process (_ProcessWriter)
            self.fd = fd
            _lock(fd)
            self.bytes = os.fstat(fd).st_size
            return
        self.fd = os.open(self.path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
        try:
            _lock(self.fd)
            self._append((",".join(columns) + "\n").encode("ascii"))
        except BaseException:
            self.close()
            raise

    def _append(self, raw: bytes) -> None:
        view = memoryview(raw)
        try:
            while view:
                n = os.write(self.fd, view)
                view = view[n:]
            if self._fsync:
                os.fsync(self.fd)
        except OSError:
            try:
                os.ftruncate(self.fd, self.bytes)   # back to the last whole block
            except OSError:
                pass
            raise
        self.bytes += len(raw)

    def write(self, block: np.ndarray) -> Optional[np.ndarray]:
        block = np.asarray(block, dtype=np.float64)
        n = len(block)
        if n == 0:
            return block if self._parse else None
        text = (self._row_fmt * n) % tuple(block.ravel().tolist())
        self._append(text.encode("ascii"))
        self.rows += n
        if not self._parse:
            return None
        return np.fromstring(text[:-1].replace("\n", ","), sep=",").reshape(n, self.n_cols)

    def close(self) -> None:
        if self.fd is not None:
            os.close(self.fd)
            self.fd = None


class ResultsSink:
    """The master's sink for a flight into ``out_dir``: checks the free space
    against the table's size before the first step, then streams the rows to
    results.partial.csv (:class:`CsvChunkWriter`) and the metrics into a
    :class:`SummaryStream`.

    ``writer="process"`` (the default on POSIX): formatting, writing, fsync and
    metrics run in a helper process started at construction (so its start-up
    overlaps the loading of the FMUs), fed the raw float64 blocks through a
    pipe; the flight loop only copies bytes into the pipe.  The helper ignores
    Ctrl-C (the flight ends it cleanly) and, if the flight process is killed,
    writes the blocks it has and exits at the end of the pipe.
    ``writer="inline"``: the same in this process."""

    def __init__(self, out_dir: Path, fault_time_s: float | None, fsync: bool = True,
                 writer: Optional[str] = None, faults: Optional[list] = None):
        self.out_dir = Path(out_dir)
        self.fault_time_s = fault_time_s
        self.faults = faults          # [(sensor, mode, onset [s])]: per-fault metrics (:func:`fault_metrics`)
        self.fsync = fsync
        self.kind = writer or ("process" if os.name == "posix" else "inline")
        if self.kind not in ("process", "inline"):
            raise ValueError(f"writer {writer!r}: 'process' or 'inline'")
        self.writer: Optional[CsvChunkWriter] = None
        self.summary: Optional[SummaryStream] = None
        self.proc: Optional[_ProcessWriter] = None
        if self.kind == "process":
            try:
                self.proc = _ProcessWriter()
            except OSError:                       # cannot start a process here: write inline
                self.kind = "inline"
        self.error: Optional[OSError] = None
        self.opened = False
        self.rows = 0
        self.bytes = 0
        self._metrics: dict = {}

    @property
    def partial_path(self) -> Path:
        return self.out_dir / PARTIAL_NAME

    def open(self, columns, units, n_rows: int) -> None:
        check_free_space(self.out_dir, columns, n_rows)
        try:
            self.writer = CsvChunkWriter(self.partial_path, columns, fsync=self.fsync, parse=True)
        except FileExistsError:
            raise OutputError(f"--out {self.out_dir}: {PARTIAL_NAME} appeared while starting "
                              "(another run into the same folder?)") from None
        except OSError as exc:
            raise OutputError(f"--out {self.out_dir}: cannot create {PARTIAL_NAME} "
                              f"({exc.strerror or exc})") from None
        self.opened = True
        self.bytes = self.writer.bytes
        if self.proc is not None:
            self.proc.start(self.writer, list(columns), self.fault_time_s, self.fsync, self.faults)
        else:
            self.summary = SummaryStream(columns, self.fault_time_s, faults=self.faults)

    def write(self, block: np.ndarray) -> None:
        try:
            if self.proc is not None:
                self.proc.send(block)
                return
            rows = self.writer.write(block)
        except OSError as exc:
            self.error = exc
            raise
        self.summary.add(rows)
        self.rows, self.bytes = self.writer.rows, self.writer.bytes

    def close(self) -> None:
        """Wait for every row to be written; then :attr:`rows`, :attr:`bytes`,
        :attr:`error` and :meth:`metrics` are final."""
        if self.proc is not None:
            r = self.proc.finish()
            if r is not None:
                self.rows, self.bytes, self._metrics = r["rows"], r["bytes"], r["summary"]
                if r.get("error") and self.error is None:
                    self.error = OSError(r["error"]["errno"], r["error"]["strerror"])
            self.proc = None
        elif self.summary is not None:
            self._metrics = self.summary.result()
        if self.writer is not None:
            self.writer.close()

    def metrics(self) -> dict:
        return self._metrics


class _ProcessWriter:
    """The helper process of :class:`ResultsSink` (``writer="process"``).

    Pipe protocol, parent -> helper: a JSON set-up message (8-byte length, then
    the text), then per block an 8-byte row count and the rows as raw float64;
    a count of -1 ends.  Helper -> parent, once at the end (or at its first
    error): JSON {rows, bytes, summary, error}."""

    def __init__(self) -> None:
        import subprocess
        import sys
        self._data_r, self._data_w = os.pipe()
        self._res_r, self._res_w = os.pipe()
        try:
            import fcntl
            fcntl.fcntl(self._data_w, 1031, 2**20)      # F_SETPIPE_SZ: room for a few blocks
        except (ImportError, OSError):  # pragma: no cover - not Linux
            pass
        # the helper imports this module as the flight process does (its sys.path); a fixed
        # glibc mmap threshold returns its large per-block buffers (text, bytes) to the system
        # at once: with the default sliding threshold they fragment the heap, which then grows
        # (measured: 53 -> 93 MB over a 3600 s flight; 41 MB flat with the fixed threshold)
        env = dict(os.environ, PYTHONPATH=os.pathsep.join(p for p in sys.path if p))
        env.setdefault("MALLOC_MMAP_THRESHOLD_", str(128 * 1024))
        try:
            self.proc = subprocess.Popen(
                [sys.executable, "-c", "from cosim.flight.results import _writer_main; _writer_main()",
                 str(self._data_r), str(self._res_w)],
                pass_fds=(self._data_r, self._res_w), stdin=subprocess.DEVNULL, start_new_session=True,
                close_fds=True, env=env)
        except OSError:
            for fd in (self._data_r, self._data_w, self._res_r, self._res_w):
                os.close(fd)
            raise
        os.close(self._data_r)
        os.close(self._res_w)
        self.n_cols = 0
        self._result: Optional[dict] = None

    def start(self, writer: CsvChunkWriter, columns, fault_time_s, fsync: bool, faults=None) -> None:
        # the helper appends to the file we created (exclusively) and headed; it locks it
        # too, so the file counts as in use until the helper has written its last block
        cfg = json.dumps({"columns": columns, "fault_time_s": fault_time_s, "fsync": fsync,
                          "path": str(writer.path), "faults": faults})
        self.n_cols = len(columns)
        raw = cfg.encode()
        self._send(len(raw).to_bytes(8, "little", signed=True) + raw)

    def _send(self, raw) -> None:
        view = memoryview(raw)
        try:
            while view:
                view = view[os.write(self._data_w, view):]
        except BrokenPipeError:
            self._raise_error()

    def _raise_error(self):
        r = self._read_result()
        if r and r.get("error"):
            raise OSError(r["error"]["errno"], r["error"]["strerror"])
        raise OSError(5, "the results writer process ended unexpectedly")

    def _read_result(self) -> Optional[dict]:
        if self._result is None:
            chunks = []
            while True:
                b = os.read(self._res_r, 65536)
                if not b:
                    break
                chunks.append(b)
            self._result = json.loads(b"".join(chunks)) if chunks else {}
        return self._result

    def send(self, block: np.ndarray) -> None:
        import select
        if select.select([self._res_r], [], [], 0)[0]:     # the helper reported (an error) early
            self._raise_error()
        block = np.ascontiguousarray(block, dtype=np.float64)
        self._send(len(block).to_bytes(8, "little", signed=True))
        self._send(block.data.cast("B"))

    def finish(self) -> Optional[dict]:
        try:
            self._send((-1).to_bytes(8, "little", signed=True))
        except OSError:
            pass
        try:
            os.close(self._data_w)
        except OSError:  # pragma: no cover
            pass
        r = self._read_result()
        os.close(self._res_r)
        self.proc.wait()
        return r or None


def _writer_main() -> None:
    """The helper process of :class:`_ProcessWriter` (argv: data pipe fd, result pipe fd)."""
    import signal
    import sys
    signal.signal(signal.SIGINT, signal.SIG_IGN)     # the flight ends the run, then the pipe
    data_fd, res_fd = int(sys.argv[1]), int(sys.argv[2])
    inp = os.fdopen(data_fd, "rb", buffering=2**20)

    def read_exact(n: int) -> Optional[bytes]:
        raw = inp.read(n)
        return raw if raw is not None and len(raw) == n else None

    head = read_exact(8)
    size = -1 if head is None else int.from_bytes(head, "little", signed=True)
    raw = read_exact(size) if size > 0 else None
    if raw is None:
        return                                         # the flight never started
    cfg = json.loads(raw)
    columns = cfg["columns"]
    fd = os.open(cfg["path"], os.O_WRONLY | os.O_APPEND)
    writer = CsvChunkWriter(Path(cfg["path"]), columns, fsync=cfg["fsync"], parse=True, fd=fd)
    summary = SummaryStream(columns, cfg["fault_time_s"], faults=cfg.get("faults"))
    error = None
    n_cols = len(columns)
    while True:
        head = read_exact(8)
        if head is None:
            break                                      # the flight process is gone: keep what we have
        n = int.from_bytes(head, "little", signed=True)
        if n < 0:
            break
        raw = read_exact(8 * n * n_cols)
        if raw is None:
            break
        try:
            rows = writer.write(np.frombuffer(raw, dtype=np.float64).reshape(n, n_cols))
        except OSError as exc:
            error = {"errno": exc.errno, "strerror": exc.strerror or str(exc)}
            break
        summary.add(rows)
    out = json.dumps({"rows": writer.rows, "bytes": writer.bytes, "summary": summary.result(),
                      "error": error}).encode()
    writer.close()
    view = memoryview(out)
    try:
        while view:
            view = view[os.write(res_fd, view):]
        os.close(res_fd)
    except OSError:
        pass                      # the flight process is gone (killed): the file is what remains
    # everything is written, closed and reported: leave without the interpreter's
    # teardown (numpy and scipy loaded: some 30-50 ms the flight would wait for)
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(0)


def _lock(fd: int) -> None:
    """A shared flock on a results file while it is written: the flight process and its
    writer process both hold one, so the file counts as in use while either lives."""
    try:
        import fcntl
    except ImportError:  # pragma: no cover - not POSIX
        return
    fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)


def _locked_by_another(path: Path) -> bool:
    """Whether a process holds a flock of ``path`` (a run, or its writer, writing it now)."""
    try:
        import fcntl
    except ImportError:  # pragma: no cover
        return False
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return False
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        return False
    except OSError:
        return True
    finally:
        os.close(fd)


def iter_csv_blocks(path: Path, rows: int = 5000):
    """A results CSV read back in blocks: yields (columns, block (<= rows, m)).
    Constant memory; an incomplete last line (a killed writer) is skipped."""
    with open(path, "r", encoding="ascii") as f:
        columns = f.readline().rstrip("\n").split(",")
        while True:
            lines = f.readlines(rows * 40 * len(columns)) if rows else f.readlines()
            if not lines:
                return
            if not lines[-1].endswith("\n"):
                lines = lines[:-1]
                if not lines:
                    return
            text = "".join(lines)
            yield columns, np.fromstring(text[:-1].replace("\n", ","), sep=",").reshape(-1, len(columns))


def partial_rows(path: Path) -> tuple[int, Optional[float]]:
    """(complete rows, time of the last one [s]) in a results.partial.csv."""
    n, last, tail = 0, None, b""
    with open(path, "rb") as f:
        f.readline()
        for block in iter(lambda: f.read(2**20), b""):
            n += block.count(b"\n")
            tail = (tail + block)[-4096:]
    lines = tail.split(b"\n")
    if len(lines) >= 2 and n:
        try:
            last = float(lines[-2].split(b",", 1)[0])
        except ValueError:
            last = None
    return n, last


def check_out_dir(out_dir: Path) -> Path:
    """The output folder exists (or is created) and a file can be created in it,
    and no results.partial.csv of another run is there; raises OutputError.

    A results.partial.csv left by a run that did not finish (killed, power
    loss, disk full) is never mixed with a new run's rows, nor silently
    removed: the new run is refused until it is moved away or deleted."""
    out = check_writable_dir(out_dir)
    check_no_partial(out / PARTIAL_NAME, f"--out {out}")
    return out


def check_no_results(out_dir: Path, force: bool = False) -> None:
    """OutputError if ``out_dir`` holds the results of an earlier run, finished or
    interrupted (results.csv or summary.json), unless ``force``: a new run into it would
    replace them without a word (issue 32, item 9).  A results.partial.csv is refused
    by :func:`check_out_dir`, ``force`` or not: those rows are never deleted."""
    out = Path(out_dir)
    check_no_partial(out / PARTIAL_NAME, f"--out {out}")      # the stronger refusal first
    held = [n for n in (RESULTS_NAME, SUMMARY_NAME) if (out / n).exists()]
    if held and not force:
        what = ""
        try:
            s = json.loads((out / SUMMARY_NAME).read_text())
            state = ("interrupted" if s.get("interrupted") else
                     "finished" if s.get("completed") else "ended early")
            what = f" ({s.get('scenario')!s}, {state} at t = {s.get('end_time_s')} s)"
        except (OSError, ValueError, AttributeError):
            pass
        raise OutputError(f"--out {out}: holds {' and '.join(held)} of an earlier run{what}; "
                          "use --force to replace them, or another --out")


@contextlib.contextmanager
def removed_if_left_empty(folder: Path):
    """Remove the folders of ``folder``'s path that did not exist on entry if the block
    raises and leaves them empty (an --out made by the checks of a run that then failed
    as its FMUs started: issue 32, item 11).  A folder that holds anything is kept."""
    folder = Path(folder).absolute()
    new = []
    p = folder
    while not p.exists() and p != p.parent:
        new.append(p)
        p = p.parent
    try:
        yield folder
    except BaseException:
        for d in new:                       # the deepest first
            try:
                d.rmdir()
            except OSError:
                break
        raise


def check_writable_dir(folder: Path, what: str = "--out") -> Path:
    """``folder`` exists (or is created) and a file can be created in it; else OutputError."""
    out = Path(folder)
    if out.exists() and not out.is_dir():
        raise OutputError(f"{what} {out}: exists and is not a folder")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OutputError(f"{what} {out}: cannot create the folder ({exc.strerror or exc})") from None
    probe = out / f".ftcekf-probe-{os.getpid()}"
    try:
        fd = os.open(probe, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
        os.close(fd)
        os.unlink(probe)
    except OSError as exc:
        raise OutputError(f"{what} {out}: cannot write in the folder ({exc.strerror or exc})") from None
    return out


def check_no_partial(partial: Path, where: str) -> None:
    """OutputError if ``partial`` (the rows of a run that did not finish, or of one running now) exists."""
    partial = Path(partial)
    if not partial.exists():
        return
    if _locked_by_another(partial):
        raise OutputError(f"{where}: another run is writing {partial.name} there now")
    n, last = partial_rows(partial)
    upto = f" up to t = {last:g} s" if last is not None else ""
    raise OutputError(f"{where}: {partial.name} holds {n} rows{upto} of a run that did not "
                      f"finish; move it away or delete it before writing there again")


def check_storable(stop_time_s: float, step_size_s: float) -> int:
    """Steps of a flight, or OutputError if results.csv cannot hold them."""
    n_steps = int(round(stop_time_s / step_size_s)) if math.isfinite(stop_time_s / step_size_s) else -1
    if n_steps < 0 or n_steps > MAX_STEPS:
        raise OutputError(f"stop time {stop_time_s:g} s is {stop_time_s / step_size_s:.3g} steps of "
                          f"{step_size_s:g} s; results.csv holds at most {MAX_STEPS:.0e} steps (its time "
                          "column has 10 significant digits)")
    return n_steps


def check_free_space(out_dir: Path, columns, n_rows: int, name: str = RESULTS_NAME,
                     value_bytes: int = MAX_VALUE_BYTES) -> None:
    """OutputError if the folder's disk has less free space than the table may need."""
    need = len(",".join(columns)) + 1 + int(n_rows) * value_bytes * len(columns)
    free = free_bytes(out_dir)
    if need > free:
        raise OutputError(f"--out {out_dir}: {name} of {n_rows} rows x {len(columns)} columns may "
                          f"take up to {need / 1e6:.1f} MB, its disk has {free / 1e6:.1f} MB free")


def free_bytes(folder: Path) -> int:
    """Free space on the disk of ``folder`` for this user [bytes]."""
    return shutil.disk_usage(folder).free


def check_pair(out_dir: Path) -> Optional[str]:
    """None if out_dir holds a results.csv / summary.json pair that belong
    together (summary names the file and its size and row count), else why not."""
    out = Path(out_dir)
    res, summ = out / RESULTS_NAME, out / SUMMARY_NAME
    if not summ.exists():
        return f"{summ}: missing"
    if not res.exists():
        return f"{res}: missing"
    try:
        s = json.loads(summ.read_text())
    except (OSError, ValueError) as exc:
        return f"{summ}: unreadable ({exc})"
    if s.get("results_file") != RESULTS_NAME:
        return f"{summ}: does not name {RESULTS_NAME}"
    if s.get("results_bytes") != res.stat().st_size:
        return f"{res}: {res.stat().st_size} bytes, {summ} says {s.get('results_bytes')}"
    return None


def read_csv(path_or_bytes) -> tuple[list[str], np.ndarray]:
    """Read a results.csv -> (columns, data (n, m))."""
    if isinstance(path_or_bytes, (bytes, bytearray)):
        text = path_or_bytes.decode("ascii")
    else:
        text = Path(path_or_bytes).read_text()
    header, _, body = text.partition("\n")
    columns = header.strip().split(",")
    data = np.loadtxt(io.StringIO(body), delimiter=",", ndmin=2) if body.strip() else \
        np.empty((0, len(columns)))
    return columns, data


def write_json(path: Path, obj) -> None:
    atomic_write_bytes(path, (json.dumps(obj, indent=2, sort_keys=False, allow_nan=False) + "\n").encode())


def wrap(a: np.ndarray) -> np.ndarray:
    """Wrap angle differences [rad] to [-pi, pi)."""
    return (a + np.pi) % (2.0 * np.pi) - np.pi


class Table:
    """Column access by name on a results table."""

    def __init__(self, columns: list[str], data: np.ndarray):
        self.columns = list(columns)
        self.data = data
        self._idx = {c: i for i, c in enumerate(self.columns)}

    def __contains__(self, name: str) -> bool:
        return name in self._idx

    def __getitem__(self, name: str) -> np.ndarray:
        try:
            return self.data[:, self._idx[name]]
        except KeyError:
            raise KeyError(f"results have no column {name!r}") from None

    @property
    def t(self) -> np.ndarray:
        return self["time"]


def window_mask(t: np.ndarray, start: float, end: float, closed_start: bool) -> np.ndarray:
    eps = 1e-9
    lo = t >= start - eps if closed_start else t > start + eps
    return lo & (t <= end + eps)


def attitude_errors_rad(tab: Table, estimator: str = "FTCEKF", plant: str = "Quadrotor") -> dict:
    """Wrapped estimation errors est - true [rad] per angle."""
    return {label: wrap(tab[f"{estimator}.{v}_hat"] - tab[f"{plant}.{v}"]) for label, v in ANGLES}


def rmse_deg(tab: Table, estimator: str = "FTCEKF", plant: str = "Quadrotor") -> dict:
    """RMSE [deg] per Table 5 window: {window: {roll, pitch, yaw, magnitude}}.

    magnitude = sqrt(roll^2 + pitch^2 + yaw^2) of the three RMSEs (it
    reproduces Table 5's "Magnitude of Error" column from its RMSE columns).
    A window the run did not reach gives None values; one it ended inside is
    computed over the part flown and carries ``partial_to_s`` (the end time).
    """
    out = {}
    if f"{estimator}.phi_hat" not in tab:
        return out
    err = attitude_errors_rad(tab, estimator, plant)
    t = tab.t
    t_end = float(t[-1]) if len(t) else 0.0
    for label, a, b, closed in WINDOWS:
        m = window_mask(t, a, b, closed)
        if not m.any():
            out[label] = {"roll": None, "pitch": None, "yaw": None, "magnitude": None}
            continue
        vals = {k: float(np.degrees(math.sqrt(float(np.mean(e[m] ** 2))))) for k, e in err.items()}
        vals["magnitude"] = math.sqrt(sum(v * v for v in vals.values()))
        if t_end < b - 1e-9:
            vals["partial_to_s"] = t_end   # the flight ended inside the window: RMSE over the part flown
        out[label] = vals
    return out


def position_rms_m(tab: Table, start_s: float, plant: str = "Quadrotor", ctrl: str = "SMC") -> float | None:
    """RMS of the 3-D position tracking error [m] over [start_s, end]."""
    t = tab.t
    m = t >= start_s - 1e-9
    if not m.any():
        return None
    e2 = sum((tab[f"{plant}.{a}"][m] - tab[f"{ctrl}.{a}_d"][m]) ** 2 for a in ("x", "y", "z"))
    # the exactly rounded sum: the same number whichever blocks the rows come in (SummaryStream)
    return float(math.sqrt(math.fsum(e2) / len(e2)))


def detection(tab: Table, fault_time_s: float | None, estimator: str = "FTCEKF") -> dict:
    """Detection time [s] (first sample with the fault flag set), delay, and the
    estimated and true positions [m] at detection."""
    res = {"detection_time_s": None, "detection_delay_s": None, "false_alarm": False,
           "position_at_detection_m": None, "estimated_position_at_detection_m": None}
    name = f"{estimator}.fault_flag"
    if name not in tab:
        return res
    flag = tab[name] > 0.5
    if not flag.any():
        return res
    i = int(np.argmax(flag))
    td = float(tab.t[i])
    res["detection_time_s"] = td
    if fault_time_s is not None:
        res["detection_delay_s"] = td - fault_time_s
        res["false_alarm"] = td < fault_time_s - 1e-9
    else:
        res["false_alarm"] = True
    res["position_at_detection_m"] = [float(tab[f"Quadrotor.{a}"][i]) for a in ("x", "y", "z")]
    res["estimated_position_at_detection_m"] = [float(tab[f"{estimator}.{a}_hat"][i])
                                                for a in ("x", "y", "z")]
    return res


#: Sensors with a latched ``<estimator>.fault_<sensor>`` column, in report order.
FAULT_SENSORS = MONITORED_SENSORS


def _test_name(code: float) -> str:
    """The name of a ``fault_test_<sensor>`` code (estimator_fmu.monitor.FAULT_TESTS)."""
    from estimator_fmu.monitor import FAULT_TESTS     # scipy: imported only when a fault rises
    if not math.isfinite(code):
        return "unknown"
    i = int(round(code))
    return FAULT_TESTS[i] if 0 <= i < len(FAULT_TESTS) else f"code {i}"


#: The test that clears a declared sensor (``faults_cleared``'s "test"): the monitor's
#: re-admission, every test passing for ``readmit_<sensor>_s`` (doubled at each new declaration).
CLEARING_TEST = "readmission"


class FaultTransitions:
    """``faults_declared`` / ``faults_cleared`` of summary.json from the rows as they pass.

    A declaration is a row where ``<estimator>.fault_<sensor>`` is 1 (> 0.5) and the row
    before was 0 (the first row counts as following a 0); a clearing is a row where it
    is 0 after a 1.  A declaration is ``{"sensor", "time_s" [s], "test"}``, ``test`` being
    FAULT_TESTS[``fault_test_<sensor>``] on the declaring row (None for a table without
    the test column).  A clearing is ``{"sensor", "time_s" [s], "test", "declared_by"}``:
    ``test`` is the one that cleared it, :data:`CLEARING_TEST` (the monitor's re-admission:
    every test passed for the re-admission time), ``declared_by`` the test of the
    declaration it ends.  The lists are in time order, sensors of one
    row in :data:`FAULT_SENSORS` order; the same whichever blocks the rows come in."""

    def __init__(self, columns, estimator: str = "FTCEKF"):
        idx = {c: i for i, c in enumerate(columns)}
        self._cols = [(s, idx[f"{estimator}.fault_{s}"], idx.get(f"{estimator}.fault_test_{s}"))
                      for s in FAULT_SENSORS if f"{estimator}.fault_{s}" in idx]
        self._prev = [False] * len(self._cols)
        self._test: list[Optional[str]] = [None] * len(self._cols)   # of the open declaration
        self._declared: list[tuple] = []
        self._cleared: list[tuple] = []

    @property
    def present(self) -> bool:
        """Whether the table has any fault_<sensor> column."""
        return bool(self._cols)

    def add(self, block: np.ndarray) -> None:
        if len(block) == 0:
            return
        t = block[:, 0]
        for n, (s, j, jt) in enumerate(self._cols):
            on = block[:, j] > 0.5
            before = np.empty_like(on)
            before[0] = self._prev[n]
            before[1:] = on[:-1]
            rises, falls = np.flatnonzero(on & ~before), np.flatnonzero(before & ~on)
            if not (len(rises) or len(falls)):
                self._prev[n] = bool(on[-1])
                continue
            # rises and falls alternate: walk them in row order
            for i in sorted(rises.tolist() + falls.tolist()):
                if on[i]:
                    self._test[n] = _test_name(float(block[i, jt])) if jt is not None else None
                    self._declared.append((float(t[i]), n, s, self._test[n]))
                else:
                    self._cleared.append((float(t[i]), n, s, self._test[n]))
            self._prev[n] = bool(on[-1])

    def result(self) -> dict:
        declared = [{"sensor": s, "time_s": ts, "test": test} for ts, _, s, test in sorted(self._declared)]
        cleared = [{"sensor": s, "time_s": ts, "test": CLEARING_TEST, "declared_by": test}
                   for ts, _, s, test in sorted(self._cleared)]
        return {"faults_declared": declared, "faults_cleared": cleared}


def fault_transitions(tab: Table, estimator: str = "FTCEKF") -> dict:
    """``faults_declared`` / ``faults_cleared`` of a whole table (:class:`FaultTransitions`);
    {} if it has no fault_<sensor> column."""
    ft = FaultTransitions(tab.columns, estimator)
    if not ft.present:
        return {}
    ft.add(tab.data)
    return ft.result()


def summarize(tab: Table, fault_time_s: float | None, faults: Optional[list] = None) -> dict:
    """The metrics that go into summary.json, from a results table; with ``faults``
    [(sensor, mode, onset [s])] also :func:`fault_metrics`."""
    t = tab.t
    last = len(t) - 1
    out = {
        "end_time_s": float(t[last]) if len(t) else None,
        "final_position_m": [float(tab[f"Quadrotor.{a}"][last]) for a in ("x", "y", "z")] if len(t) else None,
        "rmse_deg": rmse_deg(tab),
    }
    if "FTCEKF.x_hat" in tab and len(t):
        out["final_estimated_position_m"] = [float(tab[f"FTCEKF.{a}_hat"][last]) for a in ("x", "y", "z")]
    if "FTCEKF.active_mode" in tab and len(t):
        out["active_mode_end"] = int(round(float(tab["FTCEKF.active_mode"][last])))
    out.update(detection(tab, fault_time_s))
    out.update(fault_transitions(tab))
    if "SMC.x_d" in tab:
        out["position_rms_error_m_from_10s"] = position_rms_m(tab, 10.0)
    phi, theta = tab["Quadrotor.phi"], tab["Quadrotor.theta"]
    out["max_abs_roll_deg"] = float(np.degrees(np.max(np.abs(phi)))) if len(t) else None
    out["max_abs_pitch_deg"] = float(np.degrees(np.max(np.abs(theta)))) if len(t) else None
    if faults is not None:
        acc = AfterFaultRmse(tab.columns, faults)
        acc.add(tab.data)
        out.update(fault_metrics(faults, out.get("faults_declared"), acc.result(out["end_time_s"])))
    return out


#: Length of the RMSE window after each fault, ]tf, tf + AFTER_FAULT_WINDOW_S] [s] (Table 5's 30 s).
AFTER_FAULT_WINDOW_S = 30.0


def _failed_sensors(sensor: str) -> tuple[str, ...]:
    """The monitored sensors a scenario fault of ``sensor`` fails ("gps": position and velocity)."""
    return ("gps_pos", "gps_vel") if sensor == "gps" else (sensor,)


class AfterFaultRmse:
    """The attitude RMSE [deg] over ]tf, tf + 30] after each fault, accumulated block by
    block with exact sums (the same numbers whichever blocks the rows come in)."""

    def __init__(self, columns, faults, estimator: str = "FTCEKF", plant: str = "Quadrotor"):
        idx = {c: i for i, c in enumerate(columns)}
        self.faults = [(str(s), str(m), float(t)) for s, m, t in (faults or ()) if s != "none"]
        self._j = [(idx.get(f"{estimator}.{v}_hat"), idx.get(f"{plant}.{v}")) for _, v in ANGLES]
        self._ok = all(a is not None and b is not None for a, b in self._j)
        self._sums = [[ExactSum() for _ in ANGLES] for _ in self.faults]
        self._n = [0] * len(self.faults)

    def add(self, block: np.ndarray) -> None:
        if not self._ok or len(block) == 0:
            return
        t = block[:, 0]
        for k, (_, _, tf) in enumerate(self.faults):
            m = window_mask(t, tf, tf + AFTER_FAULT_WINDOW_S, False)
            if not m.any():
                continue
            for a, (je, jt) in enumerate(self._j):
                e = wrap(block[m, je] - block[m, jt])
                self._sums[k][a].add(e * e)
            self._n[k] += int(m.sum())

    def result(self, end_time_s: Optional[float]) -> list[dict]:
        out = []
        for k, (sensor, mode, tf) in enumerate(self.faults):
            end = tf + AFTER_FAULT_WINDOW_S
            d = {"sensor": sensor, "mode": mode, "time_s": tf, "window": f"]{tf:g},{end:g}]"}
            if not self._ok or self._n[k] == 0:
                d.update(roll=None, pitch=None, yaw=None, magnitude=None)
            else:
                for (label, _), acc in zip(ANGLES, self._sums[k]):
                    d[label] = float(np.degrees(math.sqrt(acc.value() / self._n[k])))
                d["magnitude"] = math.sqrt(sum(d[label] ** 2 for label, _ in ANGLES))
                if end_time_s is not None and end_time_s < end - 1e-9:
                    d["partial_to_s"] = end_time_s     # the flight ended inside the window
            out.append(d)
        return out


def fault_metrics(faults, declared: Optional[list], after: list[dict]) -> dict:
    """summary.json's per-fault and per-sensor metrics (issue 32, item 7):

    * ``false_alarms``: per monitored sensor, its declarations that are false alarms (of a
      sensor that did not fail, or before its first onset): ``{sensor: {"count", "first_time_s",
      "test"}}``; ``false_alarm`` (kept) is the gyro detector's alone.
    * ``false_alarm_any``: whether any sensor has one.
    * ``rmse_after_faults_deg``: per fault, the attitude RMSE over ]tf, tf + 30]
      (:class:`AfterFaultRmse`), whatever the fault times (the Table 5 windows stay the paper's).
    """
    onset: dict[str, float] = {}
    for sensor, _, tf in faults or ():
        if sensor == "none":
            continue
        for s in _failed_sensors(str(sensor)):
            onset[s] = min(onset.get(s, math.inf), float(tf))
    fa = {s: {"count": 0, "first_time_s": None, "test": None} for s in FAULT_SENSORS}
    for e in declared or ():
        s = e["sensor"]
        if s not in fa:
            continue
        if s not in onset or e["time_s"] < onset[s] - 1e-9:
            f = fa[s]
            f["count"] += 1
            if f["first_time_s"] is None:
                f["first_time_s"], f["test"] = e["time_s"], e["test"]
    return {"false_alarms": fa, "false_alarm_any": any(f["count"] for f in fa.values()),
            "rmse_after_faults_deg": after}


class ExactSum:
    """The exact sum of float64 values, kept as an integer multiple of 2**-1126
    (every finite double is one); :meth:`value` is the correctly rounded sum,
    the same as :func:`math.fsum` of the same values in any order and blocks."""

    _SCALE = 1126                      # 1074 (smallest subnormal) + 52

    def __init__(self) -> None:
        self._int = 0
        self._special = 0.0            # inf / nan among the values (they propagate as in fsum)

    def add(self, values) -> None:
        x = np.asarray(values, dtype=np.float64).ravel()
        fin = np.isfinite(x)
        if not fin.all():
            self._special = self._special + float(np.sum(x[~fin]))
            x = x[fin]
        for i in range(0, len(x), 1024):           # int64 sums of < 2**53 values: no overflow
            m, e = np.frexp(x[i:i + 1024])
            mant = (m * 2.0**53).astype(np.int64)
            shift = e.astype(np.int64) + (self._SCALE - 53)
            for u in np.unique(shift):
                self._int += int(mant[shift == u].sum()) << int(u)

    def value(self) -> float:
        if self._special != 0.0 or math.isnan(self._special):
            return self._special
        return self._int / (1 << self._SCALE)


class SummaryStream:
    """The metrics of :func:`summarize`, accumulated block by block from the
    rows as written; :meth:`result` equals ``summarize(Table(all rows), fault_time_s)``
    (tests/test_streaming.py) while keeping only the rows of the RMSE windows."""

    def __init__(self, columns, fault_time_s: float | None, estimator: str = "FTCEKF",
                 plant: str = "Quadrotor", ctrl: str = "SMC", faults: Optional[list] = None):
        self.columns = list(columns)
        self.fault_time_s = fault_time_s
        self.faults = faults
        self._after = AfterFaultRmse(self.columns, faults) if faults is not None else None
        self._idx = {c: i for i, c in enumerate(self.columns)}
        self._keep_to = max(w[2] for w in WINDOWS) + 1e-6   # the windows' rows (window_mask eps: 1e-9)
        self._kept: list[np.ndarray] = []
        self._last: Optional[np.ndarray] = None
        self._flag: Optional[np.ndarray] = None
        self._flag_j = self._idx.get(f"{estimator}.fault_flag")
        self._max: dict[str, float] = {}
        self._abs_j = {k: self._idx.get(f"{plant}.{v}") for k, v in (("roll", "phi"), ("pitch", "theta"))}
        pos = [(self._idx.get(f"{plant}.{a}"), self._idx.get(f"{ctrl}.{a}_d")) for a in ("x", "y", "z")]
        self._pos_j = pos if f"{ctrl}.x_d" in self._idx else None
        self._pos_sum = ExactSum()
        self._pos_n = 0
        self._faults = FaultTransitions(self.columns, estimator)
        self.rows = 0

    def add(self, block: np.ndarray) -> None:
        if len(block) == 0:
            return
        t = block[:, 0]
        keep = t <= self._keep_to
        if keep.any():
            self._kept.append(block[keep].copy())
        self._last = block[-1].copy()
        if self._flag is None and self._flag_j is not None:
            f = block[:, self._flag_j] > 0.5
            if f.any():
                self._flag = block[int(np.argmax(f))][None, :].copy()
        self._faults.add(block)
        if self._after is not None:
            self._after.add(block)
        for k, j in self._abs_j.items():
            if j is not None:
                m = np.max(np.abs(block[:, j]))
                self._max[k] = m if k not in self._max else np.maximum(self._max[k], m)
        if self._pos_j is not None:
            m = t >= 10.0 - 1e-9                         # position_rms_m(tab, 10.0)
            if m.any():
                e2 = sum((block[m, i] - block[m, j]) ** 2 for i, j in self._pos_j)
                self._pos_sum.add(e2)
                self._pos_n += int(m.sum())
        self.rows += len(block)

    def result(self) -> dict:
        """The summary metrics ({} before the first row)."""
        if self._last is None:
            return {}
        kept = self._kept
        if not kept or kept[-1][-1, 0] != self._last[0]:
            kept = kept + [self._last[None, :]]
        small = Table(self.columns, np.vstack(kept))     # window rows + the last row
        last = self._last
        out = {
            "end_time_s": float(last[0]),
            "final_position_m": [float(small[f"Quadrotor.{a}"][-1]) for a in ("x", "y", "z")],
            "rmse_deg": rmse_deg(small),
        }
        if "FTCEKF.x_hat" in self._idx:
            out["final_estimated_position_m"] = [float(last[self._idx[f"FTCEKF.{a}_hat"]]) for a in ("x", "y", "z")]
        if "FTCEKF.active_mode" in self._idx:
            out["active_mode_end"] = int(round(float(last[self._idx["FTCEKF.active_mode"]])))
        flag_rows = self._flag if self._flag is not None else np.empty((0, len(self.columns)))
        out.update(detection(Table(self.columns, flag_rows), self.fault_time_s))
        if self._faults.present:
            out.update(self._faults.result())
        if self._pos_j is not None:
            out["position_rms_error_m_from_10s"] = (float(math.sqrt(self._pos_sum.value() / self._pos_n))
                                                     if self._pos_n else None)
        for k in ("roll", "pitch"):
            if k not in self._max:
                raise KeyError(f"results have no column {'Quadrotor.phi' if k == 'roll' else 'Quadrotor.theta'!r}")
            out[f"max_abs_{k}_deg"] = float(np.degrees(self._max[k]))
        if self._after is not None:
            out.update(fault_metrics(self.faults, out.get("faults_declared"),
                                     self._after.result(out["end_time_s"])))
        return out
