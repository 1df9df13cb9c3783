"""The output folder of a campaign: per-run files written as results arrive, the
manifest, the combined table, and the checks that let ``--resume`` finish a campaign.

Output folder layout (``--out DIR``)::

    DIR/campaign.json        manifest: the spec, the number of draws, the ROC grids
    DIR/runs/<run_id>.json   one file per finished run (params + metrics), written
                             atomically the moment the run's result arrives
    DIR/runs.parquet         the combined table, rebuilt from runs/*.json (every
    DIR/runs.csv             30 s while running and at the end); same rows as CSV
    DIR/verify_fmu.json      --verify-fmu: FMU vs core comparison
    DIR/report.md, *.png     cosim.studies.campaign.report

The per-run files are the truth: an interrupted campaign keeps every run that
finished, ``--resume`` flies only the missing ones (checking that each kept
run has the parameters the spec gives it now, :func:`prepare`), and the table can
always be rebuilt from them (:func:`rebuild_table`).
"""
from __future__ import annotations

import json
import math
import platform
import time
from dataclasses import fields
from pathlib import Path
from typing import Optional

import numpy as np

from cosim.fmi.archive import atomic_write_bytes
from cosim.studies.campaign.metrics import NIS_PFA_GRID, PAPER_MU_GRID, WINDOWS
from cosim.studies.campaign.params import RunParams
from cosim.studies.campaign.spec import CampaignSpec, RunSpec, spec_from_source

FORMAT_VERSION = 1


class CampaignError(ValueError):
    """The output folder does not fit the campaign (exit code 2)."""


def _jsonable(v):
    if isinstance(v, float) and not math.isfinite(v):
        return None
    if isinstance(v, (np.floating,)):
        return _jsonable(float(v))
    if isinstance(v, np.integer):
        return int(v)
    if isinstance(v, np.bool_):
        return bool(v)
    if isinstance(v, dict):
        return {k: _jsonable(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_jsonable(x) for x in v]
    return v


class RunStore:
    """The output folder of one campaign."""

    def __init__(self, out_dir: Path):
        self.dir = Path(out_dir)
        self.runs_dir = self.dir / "runs"

    @property
    def manifest_path(self) -> Path:
        return self.dir / "campaign.json"

    def write_run(self, rec: dict) -> None:
        atomic_write_bytes(self.runs_dir / f"{rec['run_id']}.json",
                           json.dumps(_jsonable(rec), allow_nan=False).encode())

    def read_runs(self) -> dict[str, dict]:
        """run_id -> record, for every readable per-run file (a damaged one is skipped: it is re-run)."""
        out = {}
        if not self.runs_dir.is_dir():
            return out
        for f in sorted(self.runs_dir.glob("*.json")):
            try:
                rec = json.loads(f.read_text())
                if rec.get("run_id") == f.stem and "metrics" in rec:
                    out[f.stem] = rec
            except (OSError, ValueError):
                continue
        return out

    def write_manifest(self, m: dict) -> None:
        atomic_write_bytes(self.manifest_path, (json.dumps(_jsonable(m), indent=2) + "\n").encode())

    def read_manifest(self) -> Optional[dict]:
        if not self.manifest_path.exists():
            return None
        return json.loads(self.manifest_path.read_text())


def record_row(rec: dict) -> dict:
    """One flat table row from a per-run record: ids, parameters, metrics."""
    row = {k: rec.get(k, "") for k in ("run_id", "draw", "cell", "cell_label", "case_label", "params_hash")}
    for k, v in rec["params"].items():
        row[k] = v
    for k, v in rec["metrics"].items():
        row[k] = v
    return row


#: Table columns that hold text (every other column is numeric or boolean).
STRING_COLUMNS = frozenset(["run_id", "cell_label", "case_label", "params_hash", "end_reason", "detector_reason",
                            "monitor_detector_reason", "error", "worker"]
                           + [f.name for f in fields(RunParams) if isinstance(getattr(RunParams(), f.name), str)])


def rows_to_columns(rows: list[dict]) -> dict[str, np.ndarray]:
    """Columns (union of keys, NaN/"" filled), numeric columns as float arrays, others object."""
    keys: list[str] = []
    seen = set()
    for r in rows:
        for k in r:
            if k not in seen:
                seen.add(k)
                keys.append(k)
    cols = {}
    for k in keys:
        vals = [r.get(k) for r in rows]
        kinds = {type(v) for v in vals if v is not None}
        if not kinds and k not in STRING_COLUMNS:
            kinds = {float}            # all "not applicable": a numeric column of NaN
        if kinds and kinds <= {int, float, bool}:
            if kinds == {bool}:
                cols[k] = np.array([bool(v) if v is not None else False for v in vals])
            else:
                cols[k] = np.array([math.nan if v is None else float(v) for v in vals])
        else:
            cols[k] = np.array(["" if v is None else str(v) for v in vals], dtype=object)
    return cols


def parquet_skipped() -> Optional[str]:
    """Why runs.parquet is not written (pyarrow cannot be imported: it comes with the
    ``campaign`` extra, not with a plain ``pip install``), or None if it is."""
    try:
        import pyarrow  # noqa: F401
        import pyarrow.parquet  # noqa: F401
    except ImportError as exc:
        return (f"runs.parquet not written: pyarrow is not installed ({exc.name or exc}); "
                "pip install 'ftcekf-cosim[campaign]' for it")
    return None


def rebuild_table(out_dir: Path) -> tuple[int, Path]:
    """Rebuild runs.parquet (if pyarrow is installed) and runs.csv from runs/*.json."""
    store = RunStore(out_dir)
    recs = store.read_runs()
    rows = [record_row(recs[k]) for k in sorted(recs)]
    cols = rows_to_columns(rows)
    import csv
    import io
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(list(cols))
    for i in range(len(rows)):
        out = []
        for k, c in cols.items():
            v = c[i]
            if isinstance(v, (float, np.floating)):
                out.append("" if not math.isfinite(v) else repr(float(v)))
            elif isinstance(v, (bool, np.bool_)):
                out.append("true" if v else "false")
            else:
                out.append(v)
        w.writerow(out)
    atomic_write_bytes(store.dir / "runs.csv", buf.getvalue().encode())
    path = store.dir / "runs.csv"
    if parquet_skipped() is not None:
        # no stale runs.parquet next to a runs.csv that is not its table any more
        (store.dir / "runs.parquet").unlink(missing_ok=True)
        return len(rows), path
    import pyarrow as pa
    import pyarrow.parquet as pq
    table = pa.table({k: (pa.array(list(v), type=pa.string()) if v.dtype == object else pa.array(v))
                      for k, v in cols.items()}) if rows else pa.table({})
    sink = pa.BufferOutputStream()
    pq.write_table(table, sink)
    atomic_write_bytes(store.dir / "runs.parquet", sink.getvalue().to_pybytes())
    return len(rows), store.dir / "runs.parquet"


def load_columns(out_dir: Path) -> dict[str, np.ndarray]:
    """The campaign table as columns, always rebuilt from the per-run files."""
    recs = RunStore(out_dir).read_runs()
    return rows_to_columns([record_row(recs[k]) for k in sorted(recs)])


def code_digest() -> str:
    """SHA-256 (16 hex digits) of the source files that determine a run's numbers: the four
    cores, cosim/flight/coreloop.py and cosim/studies/campaign/*.py (recorded in the manifest; a resumed
    campaign warns when it changed)."""
    import hashlib
    import importlib
    h = hashlib.sha256()
    files = []
    for pkg in ("plant_fmu", "sensors_fmu", "estimator_fmu", "controller_fmu", "cosim.studies.campaign"):
        d = Path(importlib.import_module(pkg).__file__).parent
        files += sorted(f for f in d.glob("*.py") if f.name != "slave.py")
    files.append(Path(importlib.import_module("cosim.flight.coreloop").__file__))
    for f in files:
        h.update(f.name.encode())
        h.update(f.read_bytes())
    return h.hexdigest()[:16]


def _manifest(spec: CampaignSpec, draws: int, runs: list[RunSpec]) -> dict:
    return {"format_version": FORMAT_VERSION, "name": spec.name, "description": spec.description,
            "code_digest": code_digest(),
            "draws": draws, "cells": spec.cell_labels,
            "n_runs": len(runs), "spec": spec.source,
            "roc_grids": {"nis_pfa": list(NIS_PFA_GRID), "paper_mu": list(PAPER_MU_GRID)},
            "windows": WINDOWS, "python": platform.python_version(), "updated": time.strftime("%Y-%m-%dT%H:%M:%S")}


def prepare(spec: CampaignSpec, out_dir: Path, draws: Optional[int], resume: bool):
    """Expand the spec and check the folder; returns (runs, done_ids, store)."""
    store = RunStore(out_dir)
    runs = spec.expand(draws)
    existing = store.read_runs()
    if existing and not resume:
        raise CampaignError(f"{out_dir}: holds {len(existing)} finished runs; use --resume to finish the "
                            f"campaign or a new --out folder")
    old = store.read_manifest()
    if resume and old is not None and old.get("name") != spec.name:
        raise CampaignError(f"{out_dir}: was campaign {old.get('name')!r}, not {spec.name!r}")
    by_id = {r.run_id: r for r in runs}
    done = set()
    changed = []
    for rid, rec in existing.items():
        r = by_id.get(rid)
        if r is None:
            continue
        if rec.get("params_hash") != r.params_hash():
            changed.append(rid)
        else:
            done.add(rid)
    if changed:
        raise CampaignError(f"{out_dir}: {len(changed)} finished runs (e.g. {changed[0]}) have other "
                            f"parameters than the spec gives them now; the spec changed: use a new --out")
    store.dir.mkdir(parents=True, exist_ok=True)
    man = _manifest(spec, len(runs) // max(1, len(spec.cells)), runs)
    if old is not None and done and old.get("code_digest") not in (None, man["code_digest"]):
        man["code_digest_history"] = old.get("code_digest_history", []) + [old["code_digest"]]
    store.write_manifest(man)
    return runs, done, store


def load_campaign_spec(out_dir: Path) -> CampaignSpec:
    """The spec stored in a campaign folder's manifest."""
    m = RunStore(out_dir).read_manifest()
    if m is None:
        raise CampaignError(f"{out_dir}: no campaign.json (not a campaign folder)")
    return spec_from_source(m["spec"])
