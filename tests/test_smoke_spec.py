"""The shipped smoke spec meets its own targets, or says why not (issue 32, item 5).

Flown as the issue did (``--runs 2``), through the installed command outside the checkout:
no flight declares a sensor falsely (every flight declared GPS position and velocity at about
9.5 s before), and every target its report marks "not met" is named in the spec's comments
with the reason (a line ``# * not met: "<target>": ...``).
"""
from __future__ import annotations

import json
import re
from pathlib import Path

import pytest
from cli_helpers import ftcekf_outside

pytestmark = pytest.mark.fmu
SMOKE = Path(__file__).resolve().parents[1] / "examples" / "campaigns" / "00_smoke.toml"


@pytest.fixture(scope="module")
def smoke(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("smoke") / "c"
    p = ftcekf_outside(out.parent, "campaign", SMOKE, "--runs", "2", "--workers", "2", "--quiet", "--out", out)
    assert p.returncode == 0, p.stderr
    return out


def test_no_flight_declares_a_sensor_falsely(smoke):
    runs = [json.loads(f.read_text()) for f in sorted((smoke / "runs").glob("*.json"))]
    assert len(runs) == 4
    for r in runs:
        m = r["metrics"]
        assert not m["ft_false_alarm"] and not m["false_alarm"], (r["run_id"], m.get("ft_false_alarm_tests"))
    text = (smoke / "report.md").read_text()
    assert "Flights with a declaration: 0; declarations: 0" in text


def test_every_target_not_met_is_explained_in_the_spec(smoke):
    text = (smoke / "report.md").read_text()
    not_met = re.findall(r"^\| ([^|]+?) \| [^|]* \| \*\*not met\*\* \|$", text, flags=re.M)
    met = re.findall(r"^\| ([^|]+?) \| [^|]* \| \*\*met\*\* \|$", text, flags=re.M)
    assert len(met) >= 3, text                      # no crash, right sensor, delay
    spec = SMOKE.read_text()
    for target in not_met:
        assert f'# * not met: "{target.strip()}"' in spec, target
