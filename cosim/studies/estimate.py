"""Offline estimation: a recorded sensor log through FTCEKF.fmu alone (fmpy).

The log is a CSV file with a header line; the columns (any order after
``time``, extra columns are ignored) are :data:`LOG_COLUMNS`:

======== ====== =============================================================
column   unit   meaning
======== ====== =============================================================
time     s      t_k; first column; strictly increasing with a constant step h
mag_*    uT     magnetometer reading at t_k, body frame x, y, z
gyro_*   rad/s  gyroscope reading at t_k (body rates p, q, r for the FMU's
                default gyro_model = body; Euler rates for euler)
gps_*    m      GPS position at t_k, earth frame x, y, z (z up)
gps_v*   m/s    GPS velocity at t_k, earth frame
gps_new  1      1 when the GPS values of the row are a new sample, else 0
u1..u3   N      thrust, roll and pitch differential thrust commands held
                over [t_{k-1}, t_k]
u4       N.m    yaw torque command held over [t_{k-1}, t_k]
======== ====== =============================================================

Timing (the same as inside the closed loop, where the master steps plant ->
sensors -> estimator -> controller): the FMU's doStep(t_{k-1}, h) projects the
estimate ahead over [t_{k-1}, t_k] with row k's u and then updates it with
row k's readings, so output row k is the estimate at t_k given the readings of
rows 1..k.  Row 0 only fixes the start time t_0: the estimate there is the
filter's X0 and row 0's readings and u are not used.  A sensor reading may be
``nan`` or empty (a missing sample: the filter skips it); time, u and gps_new
must be given on every row.

The estimates file has ``time`` then :data:`OUTPUT_COLUMNS`, one row per log
row, written with 17 significant digits (lossless).
"""
from __future__ import annotations

import csv
import io
import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Optional

import numpy as np

from cosim.fmi.archive import atomic_write_bytes, extracted_fmu

STATES = ("phi", "theta", "psi", "phi_dot", "theta_dot", "psi_dot",
          "x", "y", "z", "x_dot", "y_dot", "z_dot")

#: (column, unit, meaning) of a sensor log, in the order the files are written.
LOG_COLUMNS: tuple[tuple[str, str, str], ...] = (
    ("time", "s", "time t_k of the row (first column, constant step)"),
    ("mag_x", "uT", "magnetometer reading at t_k, body x"),
    ("mag_y", "uT", "magnetometer reading at t_k, body y"),
    ("mag_z", "uT", "magnetometer reading at t_k, body z"),
    ("gyro_x", "rad/s", "gyroscope reading at t_k, x (body rate p; phi_dot if gyro_model = euler)"),
    ("gyro_y", "rad/s", "gyroscope reading at t_k, y (body rate q; theta_dot if euler)"),
    ("gyro_z", "rad/s", "gyroscope reading at t_k, z (body rate r; psi_dot if euler)"),
    ("gps_x", "m", "GPS position at t_k, earth x"),
    ("gps_y", "m", "GPS position at t_k, earth y"),
    ("gps_z", "m", "GPS position at t_k, earth z (up)"),
    ("gps_vx", "m/s", "GPS velocity at t_k, earth x"),
    ("gps_vy", "m/s", "GPS velocity at t_k, earth y"),
    ("gps_vz", "m/s", "GPS velocity at t_k, earth z (up)"),
    ("gps_new", "1", "1 if the row's GPS values are a new sample, 0 if held (not used)"),
    ("u1", "N", "total thrust command held over [t_{k-1}, t_k]"),
    ("u2", "N", "roll differential thrust command held over [t_{k-1}, t_k]"),
    ("u3", "N", "pitch differential thrust command held over [t_{k-1}, t_k]"),
    ("u4", "N.m", "yaw torque command held over [t_{k-1}, t_k]"),
)
LOG_NAMES = tuple(c[0] for c in LOG_COLUMNS)
READINGS = LOG_NAMES[1:13]            # Real sensor inputs of the FMU (nan allowed)
COMMANDS = ("u1", "u2", "u3", "u4")
REAL_INPUTS = READINGS + COMMANDS     # set with one fmi2SetReal per step

#: Estimator outputs written per sample, after ``time``.
OUTPUT_COLUMNS: tuple[str, ...] = (tuple(s + "_hat" for s in STATES) + tuple("sigma_" + s for s in STATES)
                                   + ("fault_flag", "active_mode", "detector_statistic"))

#: Rows per block read from a log file and written to the estimates file.
BLOCK_ROWS = 1000

#: Relative tolerance on the constant time step of a log.
STEP_RTOL = 1e-6


class LogError(ValueError):
    """A sensor log is malformed; the message names the file, row and column (exit code 2)."""


class EstimateError(ValueError):
    """The estimator FMU cannot be used as asked (missing variable, bad parameter)."""


@dataclass(frozen=True)
class SensorLog:
    """A validated sensor log.

    Attributes
    ----------
    time_s : ndarray, shape (n,)
        t_0 .. t_{n-1} [s] as read.
    values : dict of str -> ndarray, shape (n,)
        One array per name of :data:`LOG_NAMES` after ``time`` (gps_new as 0.0/1.0).
    step_s : float
        The constant step h [s].
    """

    time_s: np.ndarray
    values: dict
    step_s: float
    source: str = "log"

    def __len__(self) -> int:
        return len(self.time_s)

    @property
    def t0_s(self) -> float:
        return float(self.time_s[0])

    def blocks(self, rows: int = 1000):
        """Yields (time [s] (r,), Real inputs (r, 16) in :data:`REAL_INPUTS` order, gps_new (r,) bool)."""
        inputs = np.column_stack([self.values[c] for c in REAL_INPUTS])
        gps_new = self.values["gps_new"] != 0.0
        for i in range(0, len(self), rows):
            yield self.time_s[i:i + rows], inputs[i:i + rows], gps_new[i:i + rows]


def _nice_step(h: float) -> float:
    """h rounded to 12 significant digits when that is within 1e-9 relative
    (0.010000000000000009 read from a time column -> 0.01 exactly)."""
    nice = float(f"{h:.12g}")
    return nice if abs(nice - h) <= 1e-9 * abs(h) else h


class _LogScanner:
    """Validates a sensor log row by row (constant memory), with the checks and
    messages of :func:`parse_sensor_log`; ``collect`` keeps the values."""

    def __init__(self, where: str, collect: bool):
        self.where = where
        self.collect = collect
        self.header: Optional[list] = None
        self.idx: dict = {}
        self.n = 0
        self.t0 = self.t_prev = self.h_first = self.t_last = math.nan
        self.error: Optional[LogError] = None          # first bad cell or row (raised at the end)
        self.time_error: Optional[LogError] = None     # first non-increasing time
        self.step_error: Optional[LogError] = None     # first step off the first one
        self._blank: list = []                          # blank rows not yet known to be trailing
        self._cols: dict = {c: [] for c in LOG_NAMES} if collect else {}

    def feed(self, rows) -> None:
        for row in rows:
            if self.header is None:
                if not any(c.strip() for c in row):
                    self._blank.append(row)
                    continue
                if self._blank:        # blank lines before the header
                    self.header = [c.strip() for c in self._blank[0]] or [""]
                    self._check_header()
                self.header = [c.strip() for c in row]
                self._check_header()
                continue
            if not any(c.strip() for c in row):
                self._blank.append(row)
                continue
            for b in self._blank:
                self._row(b)
            self._blank.clear()
            self._row(row)

    def _check_header(self) -> None:
        where, header = self.where, self.header
        if header[0] != "time":
            raise LogError(f"{where}: the first column is {header[0]!r}, must be 'time' [s]")
        dup = sorted({c for c in header if header.count(c) > 1})
        if dup:
            raise LogError(f"{where}: duplicated column(s) {', '.join(dup)}")
        missing = [c for c in LOG_NAMES if c not in header]
        if missing:
            raise LogError(f"{where}: missing column(s) {', '.join(missing)}; a log needs {','.join(LOG_NAMES)}")
        self.idx = {c: header.index(c) for c in LOG_NAMES}

    def _row(self, row) -> None:
        r = self.n
        self.n += 1
        if self.error is not None:
            return                                       # only counting: the first error wins
        try:
            vals = parse_log_row(row, r + 2, self.where, self.header, self.idx)
        except LogError as exc:
            self.error = exc
            return
        t = vals[0]
        if r == 0:
            self.t0 = t
        else:
            dt = t - self.t_prev
            if self.time_error is None and not dt > 0.0:
                self.time_error = LogError(
                    f"{self.where}: line {r + 2}, column time: {t!r} s is not after the previous "
                    f"row's {self.t_prev!r} s (time must increase strictly)")
            if r == 1:
                self.h_first = dt
            elif self.step_error is None and abs(dt - self.h_first) > STEP_RTOL * self.h_first:
                self.step_error = LogError(
                    f"{self.where}: line {r + 2}, column time: step {dt:.9g} s differs from the first "
                    f"step {self.h_first:.9g} s; a constant step is required (resample the log)")
        self.t_prev = self.t_last = t
        if self.collect:
            for c, v in zip(LOG_NAMES, vals):
                self._cols[c].append(v)

    def finish(self) -> float:
        """Raise the first error found; else the log's constant step h [s]."""
        where = self.where
        if self.header is None:
            raise LogError(f"{where}: empty file; expected a header line: {','.join(LOG_NAMES)}")
        if self.n < 2:
            raise LogError(f"{where}: {self.n} data row(s); at least 2 are needed (t_0 and one step)")
        for err in (self.error, self.time_error, self.step_error):
            if err is not None:
                raise err
        return _nice_step(float((self.t_last - self.t0) / (self.n - 1)))


def parse_log_row(row, line: int, where: str, header, idx) -> list:
    """The :data:`LOG_NAMES` values of one log row (a reading may be empty: nan)."""
    if len(row) != len(header):
        raise LogError(f"{where}: line {line} has {len(row)} fields, the header has {len(header)}")
    out = []
    for c in LOG_NAMES:
        cell = row[idx[c]].strip()
        if c in READINGS and cell == "":
            out.append(math.nan)
            continue
        try:
            v = float(cell)
        except ValueError:
            raise LogError(f"{where}: line {line}, column {c}: {cell!r} is not a number") from None
        if c not in READINGS and not math.isfinite(v):
            raise LogError(f"{where}: line {line}, column {c}: {cell!r} must be finite")
        if c == "gps_new" and v not in (0.0, 1.0):
            raise LogError(f"{where}: line {line}, column gps_new: {cell!r} must be 0 or 1")
        out.append(v)
    return out


def parse_sensor_log(text: str, where: str = "log") -> SensorLog:
    """Parse and validate a sensor log (see the module docstring).

    Raises
    ------
    LogError
        Missing, duplicated or misplaced column, a non-numeric or non-finite
        value where one is required, gps_new not 0/1, time not strictly
        increasing or not at a constant step, fewer than 2 rows.
    """
    sc = _LogScanner(where, collect=True)
    sc.feed(csv.reader(io.StringIO(text)))
    h = sc.finish()
    cols = {c: np.array(v, dtype=float) for c, v in sc._cols.items()}
    t = cols.pop("time")
    return SensorLog(t, cols, h, where)


def _decoded_lines(path: Path):
    """The text lines of a UTF-8 file (a BOM dropped), a bad byte reported with its offset."""
    offset = 0
    with open(path, "rb") as f:
        for k, raw in enumerate(f):
            try:
                yield raw.decode("utf-8-sig" if k == 0 else "utf-8")
            except UnicodeDecodeError as exc:
                raise LogError(f"{path}: not a UTF-8 text file ({exc.reason} at byte {offset + exc.start})") from None
            offset += len(raw)


def _open_log(path: str | Path) -> Path:
    p = Path(path)
    if not p.exists():
        raise LogError(f"{p}: no such file")
    if p.is_dir():
        raise LogError(f"{p}: is a folder, expected a CSV file")
    return p


@dataclass(frozen=True)
class SensorLogFile:
    """A validated sensor log read from its file block by block (constant
    memory): the same checks as :func:`read_sensor_log`, the values are read
    again, a block at a time, while the estimator runs (:meth:`blocks`)."""

    path: Path
    n: int
    t0_s: float
    step_s: float

    def __len__(self) -> int:
        return self.n

    @property
    def source(self) -> str:
        return str(self.path)

    def blocks(self, rows: int = 1000):
        """Yields (time [s] (r,), Real inputs (r, 16) in :data:`REAL_INPUTS` order, gps_new (r,) bool)."""
        reader = csv.reader(_decoded_lines(self.path))
        header = None
        buf: list = []
        line = 1
        for row in reader:
            if header is None:
                if not any(c.strip() for c in row):
                    line += 1
                    continue
                header = [c.strip() for c in row]
                idx = {c: header.index(c) for c in LOG_NAMES}
                line += 1
                continue
            line += 1
            if not any(c.strip() for c in row):
                continue                     # validated: blank rows are trailing ones
            buf.append(parse_log_row(row, line, str(self.path), header, idx))
            if len(buf) == rows:
                yield _split_block(buf)
                buf = []
        if buf:
            yield _split_block(buf)


_INPUT_J = [LOG_NAMES.index(c) for c in REAL_INPUTS]
_GPS_J = LOG_NAMES.index("gps_new")


def _split_block(buf: list):
    a = np.array(buf, dtype=float)
    return a[:, 0], a[:, _INPUT_J], a[:, _GPS_J] != 0.0


def scan_sensor_log(path: str | Path) -> SensorLogFile:
    """Validate a sensor log file in one pass in constant memory (the checks and
    messages of :func:`parse_sensor_log`); the values are read by
    :meth:`SensorLogFile.blocks`."""
    p = _open_log(path)
    sc = _LogScanner(str(p), collect=False)
    sc.feed(csv.reader(_decoded_lines(p)))
    h = sc.finish()
    return SensorLogFile(p, sc.n, float(sc.t0), h)


def read_sensor_log(path: str | Path) -> SensorLog:
    """Read and validate a sensor log file (:func:`parse_sensor_log`) into memory."""
    p = _open_log(path)
    raw = p.read_bytes()
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise LogError(f"{p}: not a UTF-8 text file ({exc.reason} at byte {exc.start})") from None
    return parse_sensor_log(text, str(p))


def format_table(columns, data: np.ndarray, fmt: str = "%.17g") -> bytes:
    """CSV bytes: header line, then one row per line (17 digits: lossless)."""
    buf = io.StringIO()
    np.savetxt(buf, np.asarray(data, dtype=float), fmt=fmt, delimiter=",", header=",".join(columns),
               comments="")
    return buf.getvalue().encode("ascii")


def log_from_results(columns, data: np.ndarray, sensors: str = "Sensors",
                     controller: str = "SMC") -> tuple[list[str], np.ndarray]:
    """A sensor log from a closed-loop result table (results.csv or a RunResult).

    Row k of the table holds the sensor outputs at t_k (readings of the state
    at t_k) and the controller's command computed at t_k, which the master
    holds over [t_k, t_{k+1}].  The log's row k needs the command held over
    [t_{k-1}, t_k], so the u columns are shifted down by one row; row 0's u,
    unused, repeats row 1's.

    Returns
    -------
    columns : list of str
        :data:`LOG_NAMES`.
    data : ndarray, shape (n, 18)
    """
    columns = list(columns)
    data = np.asarray(data, dtype=float)

    def col(name):
        try:
            return data[:, columns.index(name)]
        except ValueError:
            raise LogError(f"results table has no column {name!r}") from None

    if data.shape[0] < 2:
        raise LogError("results table has fewer than 2 rows")
    out = np.empty((data.shape[0], len(LOG_NAMES)))
    out[:, 0] = col("time")
    for j, name in enumerate(LOG_NAMES[1:14], start=1):
        out[:, j] = col(f"{sensors}.{name}")
    for j, name in enumerate(COMMANDS, start=14):
        u = col(f"{controller}.{name}")
        out[1:, j] = u[:-1]
        out[0, j] = u[0]
    return list(LOG_NAMES), out


def write_log_from_results(results_csv: str | Path, out_log: str | Path, fmt: str = "%.10g",
                           sensors: str = "Sensors", controller: str = "SMC") -> int:
    """:func:`log_from_results` on a results.csv read block by block (constant
    memory), written to ``out_log``; returns the number of rows."""
    from cosim.flight.results import CsvChunkWriter, iter_csv_blocks
    j_u = [LOG_NAMES.index(c) for c in COMMANDS]
    w = CsvChunkWriter(Path(out_log), LOG_NAMES, fmt=fmt, fsync=False)
    prev_u = None
    try:
        for columns, block in iter_csv_blocks(results_csv):
            # the block's first row doubled: log_from_results needs 2 rows and its row 0 is dropped
            _, log = log_from_results(columns, np.vstack([block[:1], block]), sensors, controller)
            log = log[1:]
            if prev_u is not None:
                log[0, j_u] = prev_u          # held over [t_{k-1}, t_k]: the previous block's last command
            prev_u = block[-1, [columns.index(f"{controller}.{c}") for c in COMMANDS]]
            w.write(log)
    finally:
        w.close()
    return w.rows


@dataclass
class EstimateResult:
    """Estimator outputs per log row (``time`` then :data:`OUTPUT_COLUMNS`)."""

    columns: list
    data: np.ndarray                 # (0, m) if the rows went to a sink
    completed: bool
    end_reason: str
    logs: list = field(default_factory=list)
    n_rows: int = -1                 # rows computed (in data or written by the sink)
    detection_time_s: Optional[float] = None   # first row with fault_flag set [s]

    def __post_init__(self):
        if self.n_rows < 0:
            self.n_rows = len(self.data)

    def column(self, name: str) -> np.ndarray:
        return self.data[:, self.columns.index(name)]


_STATUS = ("ok", "warning", "discard", "error", "fatal", "pending")


def run_estimator(log: SensorLog | SensorLogFile, fmu_path: str | Path, parameters: Optional[dict] = None,
                  log_sink: Optional[Callable[[str], None]] = None,
                  instance_name: str = "FTCEKF", sink=None) -> EstimateResult:
    """Drive FTCEKF.fmu alone through fmpy over a sensor log.

    Parameters
    ----------
    log : SensorLog (in memory) or SensorLogFile (read block by block)
    sink : optional
        Where the rows go, a block at a time (``write(block)``, e.g. a
        :class:`cosim.flight.results.CsvChunkWriter`): constant memory, the
        result's ``data`` is then empty.  Without one the rows are kept.
    fmu_path : path of FTCEKF.fmu
    parameters : dict, optional
        FMU parameter name -> value; ``step_size_s`` defaults to the log's step.
    log_sink : callable, optional
        Receives each FMU log line (``[warning] FTCEKF: ...``).

    Returns
    -------
    EstimateResult
        Every row computed; ``completed`` is False (with the FMU's reason) if a
        step was refused (fmi2Discard / fmi2Error).

    Raises
    ------
    EstimateError
        The FMU lacks a needed variable, a parameter is unknown or refused.
    """
    from fmpy import read_model_description
    from fmpy.fmi1 import FMICallException, calloc, free
    from fmpy.fmi2 import (FMU2Slave, fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE,
                           fmi2CallbackFunctions, fmi2CallbackLoggerTYPE, fmi2StepFinishedTYPE)

    fmu_path = Path(fmu_path)
    if not fmu_path.exists():
        raise EstimateError(f"{fmu_path}: no such FMU (run `ftcekf build`)")
    unzip_dir = extracted_fmu(fmu_path)          # size and zip-slip checks while inflating
    md = read_model_description(str(unzip_dir))
    if md.coSimulation is None:
        raise EstimateError(f"{fmu_path}: not a co-simulation FMU")
    mv = {v.name: v for v in md.modelVariables}
    for name in REAL_INPUTS + ("gps_new",):
        if name not in mv or mv[name].causality != "input":
            raise EstimateError(f"{fmu_path}: has no input {name!r}: not an FTCEKF estimator FMU")
    for name in OUTPUT_COLUMNS:
        if name not in mv or mv[name].causality != "output":
            raise EstimateError(f"{fmu_path}: has no output {name!r}: not an FTCEKF estimator FMU")
    params = {"step_size_s": log.step_s}
    params.update(parameters or {})
    for name in params:
        if name not in mv or mv[name].causality != "parameter":
            import difflib
            known = [v.name for v in md.modelVariables if v.causality == "parameter"]
            near = difflib.get_close_matches(name, known, n=5, cutoff=0.5)
            hint = (f"did you mean {', '.join(near)}?" if near else
                    f"it has {len(known)} (docs/estimator-fmu.md lists them)")
            raise EstimateError(f"FTCEKF.fmu has no parameter {name!r}; {hint}")

    logs: list[str] = []
    n_err = [0]

    def _log(env, inst, status, category, message):
        text = message.decode("utf-8", "replace") if message else ""
        text = text.removeprefix(f"{instance_name}: ")  # the slave prefixes its instance name
        line = f"[{_STATUS[status] if 0 <= status < 6 else status}] {instance_name}: {text}"
        logs.append(line)
        if status >= 3:
            n_err[0] += 1
        if log_sink is not None:
            log_sink(line)

    callbacks = fmi2CallbackFunctions()
    log_cb = fmi2CallbackLoggerTYPE(_log)
    callbacks.logger = log_cb
    callbacks.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
    callbacks.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
    callbacks.stepFinished = fmi2StepFinishedTYPE()

    n = len(log)
    h = log.step_s
    t0 = log.t0_s
    columns = ["time", *OUTPUT_COLUMNS]
    memory = sink is None
    data = np.empty((n if memory else min(n, BLOCK_ROWS), len(columns)))
    in_vr = [mv[c].valueReference for c in REAL_INPUTS]
    gps_vr = [mv["gps_new"].valueReference]
    real_out = [c for c in OUTPUT_COLUMNS if mv[c].type == "Real"]
    real_vr = [mv[c].valueReference for c in real_out]
    real_j = [columns.index(c) for c in real_out]
    flag_vr = [mv["fault_flag"].valueReference]
    mode_vr = [mv["active_mode"].valueReference]
    j_flag, j_mode = columns.index("fault_flag"), columns.index("active_mode")

    def errors() -> str:
        errs = [ln for ln in logs if ln.startswith(("[error]", "[fatal]", "[discard]"))]
        return " | ".join(errs[-2:]) or "no log message"

    fmu = FMU2Slave(guid=md.guid, unzipDirectory=str(unzip_dir),
                    modelIdentifier=md.coSimulation.modelIdentifier, instanceName=instance_name)
    fmu.instantiate(callbacks=callbacks, loggingOn=True)
    fatal = False
    j_flag_col = columns.index("fault_flag")
    state = {"rows": 0, "out": 0, "det": None}    # rows computed, rows handed to the sink

    def record(row: int, t: float) -> None:
        r = data[row if memory else row - state["out"]]
        r[0] = t
        r[real_j] = fmu.getReal(real_vr)
        r[j_flag] = float(fmu.getBoolean(flag_vr)[0])
        r[j_mode] = float(fmu.getInteger(mode_vr)[0])
        if state["det"] is None and r[j_flag_col] > 0.5:
            state["det"] = t
        state["rows"] = row + 1
        if not memory and state["rows"] - state["out"] == len(data):
            hand_over()

    def hand_over() -> None:
        k = state["rows"] - state["out"]
        if k:
            sink.write(data[:k])
            state["out"] = state["rows"]

    try:
        fmu.setupExperiment(startTime=t0)
        fmu.enterInitializationMode()
        for name, value in params.items():
            _set_parameter(fmu, mv[name], value)
        blocks = log.blocks(BLOCK_ROWS)
        times, inputs, gps_new = next(blocks)
        fmu.setReal(in_vr, inputs[0].tolist())
        fmu.setBoolean(gps_vr, [bool(gps_new[0])])
        before = n_err[0]
        try:
            fmu.exitInitializationMode()
        except FMICallException as exc:
            fatal = exc.status >= 4
            raise EstimateError(f"FTCEKF.fmu: initialization failed: {errors()}") from None
        if n_err[0] > before:
            raise EstimateError(f"FTCEKF.fmu: initialization failed: {errors()}")
        record(0, float(times[0]))
        completed, reason = True, "completed"
        k, first = 0, 1
        while completed:
            for i in range(first, len(times)):
                k += 1
                t = t0 + (k - 1) * h
                fmu.setReal(in_vr, inputs[i].tolist())
                fmu.setBoolean(gps_vr, [bool(gps_new[i])])
                try:
                    fmu.doStep(currentCommunicationPoint=t, communicationStepSize=h)
                except FMICallException as exc:
                    fatal = exc.status >= 4
                    completed = False
                    reason = (f"fmi2DoStep from t = {t:.6g} s returned {_STATUS[min(exc.status, 5)]}: "
                              f"{errors()}")
                    break
                record(k, float(times[i]))
            nxt = next(blocks, None)
            if nxt is None:
                break
            (times, inputs, gps_new), first = nxt, 0
        if not memory:
            hand_over()
        rows = state["rows"]
        out = data[:rows] if memory else np.empty((0, len(columns)))
        return EstimateResult(columns, out, completed, reason, logs, n_rows=rows,
                              detection_time_s=state["det"])
    finally:
        if not fatal:
            try:
                fmu.terminate()
            except Exception:
                pass
            try:
                fmu.freeInstance()
            except Exception:
                pass


def initial_alignment(log: "SensorLog | SensorLogFile", rows: int = 10) -> dict:
    """Initial estimates X0 from the log's first readings (FTCEKF.fmu parameters ``*0_hat``): the
    heading from the first ``rows`` magnetometer readings, the vehicle taken as level (the
    tilt is not observable without motion or an accelerometer, and converges in flight), and
    the position and velocity from the first GPS sample.  The paper's X0 (yaw estimate -60 deg, the
    rest 0) is a convergence test on its own simulated flight, not a start for a recorded one.

    psi0 [rad] solves z_mag = Rz(psi)^T m_E for a level vehicle (eq. (27) at phi = theta = 0):
    psi0 = atan2(-m_y, m_x) + atan2(m_E,y, m_E,x)."""
    from sensors_fmu.models import MAG_FIELD_EARTH_UT
    t, x, gps_new = next(iter(log.blocks(rows=max(rows, 1))))
    mag = x[:rows, 0:3]
    ok = np.all(np.isfinite(mag), axis=1)
    out: dict = {}
    if ok.any():
        mx, my = float(np.mean(mag[ok, 0])), float(np.mean(mag[ok, 1]))
        m_e = np.asarray(MAG_FIELD_EARTH_UT, dtype=float)
        psi = math.atan2(-my, mx) + math.atan2(float(m_e[1]), float(m_e[0]))
        out["psi0_hat"] = math.atan2(math.sin(psi), math.cos(psi))
        out["phi0_hat"] = out["theta0_hat"] = 0.0
    g = np.flatnonzero(np.asarray(gps_new, dtype=bool))
    if g.size:
        k = int(g[0])
        pos, vel = x[k, 6:9], x[k, 9:12]
        if np.all(np.isfinite(pos)):
            out.update(x0_hat=float(pos[0]), y0_hat=float(pos[1]), z0_hat=float(pos[2]))
        if np.all(np.isfinite(vel)):
            out.update(x_dot0_hat=float(vel[0]), y_dot0_hat=float(vel[1]), z_dot0_hat=float(vel[2]))
    return out


def _set_parameter(fmu, var, value) -> None:
    vr = [var.valueReference]
    where = f"FTCEKF.{var.name}"
    if var.type == "Real":
        try:
            fmu.setReal(vr, [float(value)])
        except (TypeError, ValueError):
            raise EstimateError(f"{where} is a Real, got {value!r}") from None
    elif var.type == "Integer":
        try:
            iv = int(value)
        except (TypeError, ValueError):
            raise EstimateError(f"{where} is an Integer, got {value!r}") from None
        if isinstance(value, bool) or iv != float(value):
            raise EstimateError(f"{where} is an Integer, got {value!r}")
        fmu.setInteger(vr, [iv])
    elif var.type == "Boolean":
        if isinstance(value, str):
            if value.lower() not in ("true", "false", "1", "0"):
                raise EstimateError(f"{where} is a Boolean (true/false), got {value!r}")
            value = value.lower() in ("true", "1")
        fmu.setBoolean(vr, [bool(value)])
    else:
        fmu.setString(vr, [str(value)])


def parse_assignments(items) -> dict:
    """``NAME=VALUE`` strings -> {name: value} (values kept as strings; typed when set)."""
    out = {}
    for item in items:
        name, sep, value = item.partition("=")
        name = name.strip()
        if not sep or not name:
            raise EstimateError(f"--set {item!r}: expected NAME=VALUE")
        out[name] = value.strip()
    return out


#: Most characters of one value of the estimates file ("%.17g": "-1.2345678901234567e+308") and its separator.
ESTIMATE_VALUE_BYTES = 25


def estimate_to_file(log: SensorLogFile, out_file: str | Path, fmu_path: str | Path,
                     parameters: Optional[dict] = None,
                     log_sink: Optional[Callable[[str], None]] = None,
                     progress: Optional[Callable[[int], None]] = None) -> EstimateResult:
    """``ftcekf estimate``: the estimates of ``log`` streamed to ``out_file`` in
    constant memory.  Before the first step: the folder of ``out_file`` is
    writable, no ``<out>.partial`` of an unfinished run is there, the file fits
    the free space.  The rows go to ``<out>.partial`` (fsync'ed block by
    block), renamed to ``out_file`` at the end, also when the FMU ends the run
    early (every row computed is kept).  If the disk fills, the partial file is
    kept (cut back to whole rows) and the result says so (``completed`` False).
    ``progress`` is called with the number of rows of each block written."""
    from cosim.flight.results import (CsvChunkWriter, OutputError, check_free_space, check_no_partial,
                                      check_writable_dir)
    from cosim.fmi.archive import fsync_folder
    out = Path(out_file)
    if out.is_dir():
        raise OutputError(f"--out {out}: is a folder, expected a file name")
    folder = check_writable_dir(out.parent)
    partial = out.with_name(out.name + ".partial")
    check_no_partial(partial, f"--out {out}")
    columns = ["time", *OUTPUT_COLUMNS]
    check_free_space(folder, columns, len(log), out.name, ESTIMATE_VALUE_BYTES)

    class _Sink:
        writer = None
        error = None

        def write(self, block):
            if self.writer is None:
                self.writer = CsvChunkWriter(partial, columns, fmt="%.17g")
            try:
                self.writer.write(block)
            except OSError as exc:
                self.error = exc
                raise
            if progress is not None:
                progress(len(block))

    sink = _Sink()
    try:
        res = run_estimator(log, fmu_path, parameters, log_sink=log_sink, sink=sink)
    except OSError as exc:
        if sink.error is None:
            raise
        rows = sink.writer.rows
        sink.writer.close()
        return EstimateResult(columns, np.empty((0, len(columns))), False,
                              f"the estimates could not be written ({exc.strerror or exc}); the first "
                              f"{rows} rows are kept in {partial}", n_rows=rows)
    except BaseException:
        if sink.writer is not None:
            sink.writer.close()
            if sink.writer.rows == 0:
                partial.unlink(missing_ok=True)
        raise
    if sink.writer is None:            # no row at all (cannot happen after initialization)
        sink.writer = CsvChunkWriter(partial, columns, fmt="%.17g")
    sink.writer.close()
    os.replace(partial, out)
    fsync_folder(folder)
    return res


def write_estimates(path: str | Path, result: EstimateResult) -> bytes:
    """Write the estimates file atomically; returns its bytes."""
    raw = format_table(result.columns, result.data)
    atomic_write_bytes(Path(path), raw)
    return raw


# ------------------------------------------------------------------ docs/estimator-fmu.md
DOC_BEGIN = "<!-- BEGIN GENERATED from FTCEKF.fmu modelDescription.xml by `python -m cosim.studies.estimate --doc` -->"
DOC_END = "<!-- END GENERATED -->"


def _cell(text) -> str:
    return "" if text is None else str(text).replace("|", "\\|").replace("\n", " ")


def variable_tables(fmu_path: str | Path) -> str:
    """Markdown tables of FTCEKF.fmu's variables: inputs and outputs (name, causality, type,
    unit, meaning) from its modelDescription.xml, then the parameters from the option schema
    (estimator_fmu.options.options_markdown), which must be the FMU's parameters."""
    from fmpy import read_model_description
    md = read_model_description(str(extracted_fmu(fmu_path)))      # size-checked extraction
    lines = ["| name | causality | type | unit | meaning |", "|---|---|---|---|---|"]
    for v in md.modelVariables:
        if v.causality in ("input", "output"):
            lines.append(f"| `{v.name}` | {v.causality} | {v.type} | {_cell(v.unit)} | {_cell(v.description)} |")
    from estimator_fmu.presets import options_markdown
    lines += ["", "Parameters (causality parameter, variability fixed: set them before "
              "fmi2ExitInitializationMode), from the option schema (`estimator_fmu.options`): the start "
              "value is the `paper` preset; the `robust` column is that preset's entry, taken by every "
              "parameter left at its start value when `preset` is `robust` or `auto`:", ""]
    params = [v.name for v in md.modelVariables if v.causality == "parameter"]
    from estimator_fmu.options import OPTIONS
    if params != [o.name for o in OPTIONS]:
        raise ValueError(f"{fmu_path}: its parameters are not the option schema's (rebuild the FMU)")
    return "\n".join(lines) + "\n" + options_markdown()


def generated_block(text: str) -> str:
    """The generated part of docs/estimator-fmu.md (between the markers)."""
    try:
        i = text.index(DOC_BEGIN) + len(DOC_BEGIN)
        j = text.index(DOC_END, i)
    except ValueError:
        raise ValueError("docs/estimator-fmu.md: generated-table markers not found") from None
    return text[i:j].strip("\n") + "\n"


def update_doc(doc_path: str | Path, fmu_path: str | Path) -> bool:
    """Rewrite the generated tables of ``doc_path``; True if the file changed."""
    p = Path(doc_path)
    text = p.read_text()
    old = generated_block(text)
    new = variable_tables(fmu_path)
    if old == new:
        return False
    i = text.index(DOC_BEGIN) + len(DOC_BEGIN)
    j = text.index(DOC_END, i)
    p.write_text(text[:i] + "\n" + new + text[j:])
    return True


if __name__ == "__main__":  # pragma: no cover - developer tool
    import argparse
    ap = argparse.ArgumentParser(description="Regenerate the variable tables of docs/estimator-fmu.md")
    ap.add_argument("--doc", default="docs/estimator-fmu.md")
    ap.add_argument("--fmu", default="fmus/FTCEKF.fmu", help="FTCEKF.fmu to read (built if missing/stale "
                    "when it is in fmus/)")
    a = ap.parse_args()
    if Path(a.fmu).parent == Path("fmus"):
        from cosim.fmi.build import build_all
        build_all(Path("fmus"), names=["FTCEKF"])
    print(f"{a.doc}: {'updated' if update_doc(a.doc, a.fmu) else 'up to date'}")
