"""An FMU counts as up to date only if it bundles today's sources: one that another version of
the project built into the same folder is newer than these sources but not theirs (a paper-s2
run then failed with "FMU FTCEKF has no variable 'preset'" instead of rebuilding)."""
from __future__ import annotations

import os
import shutil
import time
import zipfile

import pytest

from cosim.fmi.build import is_stale

pytestmark = pytest.mark.fmu


def test_an_fmu_of_other_sources_is_stale_even_when_newer(fmu_dir, tmp_path):
    shutil.copy(fmu_dir / "FTCEKF.fmu", tmp_path / "FTCEKF.fmu")
    assert not is_stale("FTCEKF", tmp_path)
    # the same archive with its bundled package renamed, as another source version names it
    other = tmp_path / "other"
    other.mkdir()
    with zipfile.ZipFile(tmp_path / "FTCEKF.fmu") as src, zipfile.ZipFile(other / "FTCEKF.fmu", "w") as dst:
        for item in src.infolist():
            name = item.filename
            if name.startswith("resources/ftcekf_ftcekf_"):
                _head, sep, rest = name[len("resources/"):].partition("/")
                name = f"resources/ftcekf_ftcekf_0000000000{sep}{rest}"
            dst.writestr(name, src.read(item))
    future = time.time() + 3600
    os.utime(other / "FTCEKF.fmu", (future, future))
    assert is_stale("FTCEKF", other)
    # an FMU that is not one of the project's builds is never overwritten (nothing of the user's lost)
    with zipfile.ZipFile(other / "FTCEKF.fmu", "w") as z:
        z.writestr("modelDescription.xml", "<fmiModelDescription/>")
    os.utime(other / "FTCEKF.fmu", (future, future))
    assert not is_stale("FTCEKF", other)
    (other / "FTCEKF.fmu").write_bytes(b"not a zip")
    os.utime(other / "FTCEKF.fmu", (future, future))
    assert not is_stale("FTCEKF", other)
