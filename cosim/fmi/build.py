"""Build the project's FMUs with pythonfmu, each one self-contained.

Every FMU bundles the project packages it imports under a package name unique
to that FMU and that source version (``ftcekf_<fmu>_<digest>``), so two FMUs,
or an FMU and the installed project, never share a module in one interpreter
(pythonfmu loads every FMU into the same Python).  Cross-package imports in the
cores are written ``from plant_fmu.dynamics import X``; the builder rewrites
those lines for the bundled copy.  The GUID is derived from the bundled sources:
unchanged sources give the same GUID.
"""
from __future__ import annotations

import contextlib
import hashlib
import importlib
import os
import re
import shutil
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path

PROJECT_PACKAGES = ("fmi_support", "plant_fmu", "sensors_fmu", "controller_fmu", "estimator_fmu")


@dataclass(frozen=True)
class FmuSpec:
    """What goes into one FMU."""

    name: str              # model identifier, FMU file name and class name
    module: str            # module of the Fmi2Slave class
    packages: tuple        # project packages to bundle


FMU_SPECS: dict[str, FmuSpec] = {
    "Quadrotor": FmuSpec("Quadrotor", "plant_fmu.slave", ("fmi_support", "plant_fmu")),
    "Sensors": FmuSpec("Sensors", "sensors_fmu.slave", ("fmi_support", "plant_fmu", "sensors_fmu")),
    "FTCEKF": FmuSpec("FTCEKF", "estimator_fmu.slave",
                      ("fmi_support", "plant_fmu", "sensors_fmu", "estimator_fmu")),
    "SMC": FmuSpec("SMC", "controller_fmu.slave", ("fmi_support", "plant_fmu", "controller_fmu")),
}

_IMPORT_RE = re.compile(r"^(\s*)from\s+(" + "|".join(PROJECT_PACKAGES) + r")((?:\.\w+)*)\s+import\b",
                        re.MULTILINE)
_BAD_IMPORT_RE = re.compile(r"^\s*import\s+(" + "|".join(PROJECT_PACKAGES) + r")\b", re.MULTILINE)


#: The cache kind (a folder of :func:`cosim.fmi.archive.cache_root`) of the FMUs built for
#: commands run outside the project's checkout: one folder per project version.
BUILT_CACHE_KIND = "fmus"


def checkout_root() -> "Path | None":
    """The project's checkout this code is imported from (an editable install, or run in
    place), or None for an installed copy: the folder with pyproject.toml, cosim/ and the
    fmus/ folder of the design (fmus/.gitkeep)."""
    root = Path(__file__).resolve().parents[2]
    if (root / "pyproject.toml").is_file() and (root / "cosim").is_dir() and (root / "fmus" / ".gitkeep").exists():
        return root
    return None


def project_version() -> str:
    try:
        from importlib.metadata import version
        return version("ftcekf-cosim")
    except Exception:  # pragma: no cover - not installed
        return "unknown"


def default_fmu_dir(cwd: "Path | None" = None) -> Path:
    """Where the commands build and find the FMUs when no --fmu-dir is given: the checkout's
    fmus/ when the command runs inside the project's checkout (the design's place), else the
    per-user cache, once per project version (``<cache>/fmus/<version>``, which
    ``ftcekf clean`` empties): not a new ./fmus in every folder a command runs in."""
    root = checkout_root()
    here = Path(cwd or Path.cwd()).resolve()
    if root is not None and (here == root or root in here.parents):
        return root / "fmus"
    from cosim.fmi.archive import cache_root
    return cache_root() / BUILT_CACHE_KIND / project_version()


class BuildError(RuntimeError):
    """An FMU could not be built; the message says which and why."""


def package_dir(pkg: str) -> Path:
    mod = importlib.import_module(pkg)
    return Path(mod.__file__).resolve().parent


def source_files(spec: FmuSpec) -> list[Path]:
    """The project sources that go into the FMU (sorted, stable)."""
    files = []
    for pkg in spec.packages:
        files.extend(sorted(p for p in package_dir(pkg).glob("*.py")))
    return files


def source_digest(spec: FmuSpec) -> str:
    h = hashlib.sha256(spec.name.encode())
    for f in source_files(spec):
        h.update(f.name.encode())
        h.update(f.read_bytes())
    return h.hexdigest()


def rewrite_imports(text: str, prefix: str, where: str) -> str:
    bad = _BAD_IMPORT_RE.search(text)
    if bad:
        raise BuildError(f"{where}: 'import {bad.group(1)}' cannot be bundled; write 'from {bad.group(1)}.<module> import ...'")
    return _IMPORT_RE.sub(lambda m: f"{m.group(1)}from {prefix}.{m.group(2)}{m.group(3)} import", text)


def fmu_path(name: str, out_dir: Path) -> Path:
    return Path(out_dir) / f"{name}.fmu"


def is_stale(name: str, out_dir: Path) -> bool:
    """True if the FMU is missing, older than any of its sources, or this project's build of other
    sources (its bundled package is not ``ftcekf_<fmu>_<digest>`` of today's: an FMU another version
    of the project built into the same folder is newer than these sources but not theirs)."""
    fmu = fmu_path(name, out_dir)
    if not fmu.exists():
        return True
    mtime = fmu.stat().st_mtime
    spec = FMU_SPECS[name]
    if any(f.stat().st_mtime > mtime for f in source_files(spec)):
        return True
    import zipfile
    ours = f"resources/ftcekf_{name.lower()}_"
    marker = f"{ours}{source_digest(spec)[:10]}/__init__.py"
    try:
        with zipfile.ZipFile(fmu) as z:
            names = z.namelist()
    except (OSError, zipfile.BadZipFile):
        return False        # not an archive of ours: left as it is (its extraction reports what is wrong)
    # one of this project's builds of other sources is rebuilt; an FMU that is not one of its
    # builds (another tool's, a hand-made one) is never overwritten
    return any(n.startswith(ours) for n in names) and marker not in names


def build_fmu(name: str, out_dir: Path) -> Path:
    """Build one FMU into ``out_dir``; returns its path."""
    from pythonfmu import FmuBuilder

    if name not in FMU_SPECS:
        raise BuildError(f"unknown FMU {name!r}; known: {', '.join(FMU_SPECS)}")
    spec = FMU_SPECS[name]
    digest = source_digest(spec)
    prefix = f"ftcekf_{name.lower()}_{digest[:10]}"
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix=f"ftcekf_build_{name}_") as tmp:
        stage = Path(tmp)
        root = stage / prefix
        root.mkdir()
        (root / "__init__.py").write_text(f'"""Bundled project sources of {name}.fmu."""\nSOURCE_DIGEST = "{digest}"\n')
        for pkg in spec.packages:
            dst = root / pkg
            dst.mkdir()
            for f in sorted(package_dir(pkg).glob("*.py")):
                (dst / f.name).write_text(rewrite_imports(f.read_text(), prefix, f"{pkg}/{f.name}"))
        script = stage / f"{prefix}_slave.py"
        script.write_text(
            f'"""Entry module of {name}.fmu (pythonfmu slavemodule)."""\n'
            f"from {prefix}.fmi_support.slave_base import keep_alive as _keep_alive\n"
            "# pythonfmu 0.7.0 re-executes this file at every fmi2Instantiate and then\n"
            "# drops one reference too many to this module's globals (PyModule_GetDict is\n"
            "# borrowed, its findClass DECREFs it): without this extra reference taken at\n"
            "# each execution, the second instance crashes the interpreter.\n"
            "_keep_alive(globals())\n"
            f"from {prefix}.{spec.module} import {name}  # noqa: F401,E402\n")
        env_key = "FTCEKF_FMU_SOURCE_DIGEST_" + name
        old = os.environ.get(env_key)
        os.environ[env_key] = digest
        try:
            dest = FmuBuilder.build_FMU(script, dest=out_dir / f"{name}.fmu.tmp-{os.getpid()}",
                                        project_files=[root])
        except Exception as exc:  # pythonfmu raises bare exceptions
            raise BuildError(f"{name}.fmu: pythonfmu build failed: {exc}") from exc
        finally:
            if old is None:
                os.environ.pop(env_key, None)
            else:
                os.environ[env_key] = old
            sys.modules.pop(script.stem, None)
            for m in [m for m in sys.modules if m == prefix or m.startswith(prefix + ".")]:
                sys.modules.pop(m)
            if str(stage) in sys.path:
                sys.path.remove(str(stage))
        final = fmu_path(name, out_dir)
        os.replace(dest, final)  # atomic: never a half-written FMU in place
        try:
            (out_dir / f"{name}.fmu.tmp-{os.getpid()}").rmdir()   # pythonfmu's (now empty) destination folder
        except OSError:
            pass
    return final


def build_all(out_dir: Path, names=None, force: bool = False, progress=None) -> list[Path]:
    """Build the named FMUs (default all) that are missing or stale."""
    names = list(FMU_SPECS) if names is None else list(names)
    for n in names:
        if n not in FMU_SPECS:
            raise BuildError(f"unknown FMU {n!r}; known: {', '.join(FMU_SPECS)}")
    built = []
    if not force and not any(is_stale(n, out_dir) for n in names):
        return built
    # two processes (two `ftcekf run` at once after an update) build one at a time: the
    # second waits for the lock and then finds the FMUs fresh
    with _build_lock(Path(out_dir)):
        for n in names:
            if force or is_stale(n, out_dir):
                built.append(build_fmu(n, out_dir))
                if progress:
                    progress(n)
    return built


@contextlib.contextmanager
def _build_lock(out_dir: Path):
    """An exclusive lock on the folder ``out_dir`` itself (POSIX flock on its descriptor: no
    lock file is left in it; none elsewhere)."""
    out_dir.mkdir(parents=True, exist_ok=True)
    try:
        import fcntl
    except ImportError:  # pragma: no cover - not POSIX
        yield
        return
    fd = os.open(out_dir, os.O_RDONLY)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        yield
    finally:
        os.close(fd)
