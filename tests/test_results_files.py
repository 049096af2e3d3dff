"""Results files are strict JSON (no NaN tokens) and describe themselves: schema, provenance, units."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from radiomap.cli import main
from radiomap.io import strict_json_bytes
from radiomap.results import SCHEMA, describe, units_of


def _strict(path: Path) -> dict:
    def no_constants(name):
        raise ValueError(f"{path}: non-standard JSON constant {name}")
    return json.loads(path.read_text(), parse_constant=no_constants)


def test_strict_bytes_and_units():
    b = strict_json_bytes({"a_m": float("nan"), "n": np.int64(3), "rate": np.float32(0.5), "x": [1.0, np.inf]})
    assert json.loads(b, parse_constant=lambda c: pytest.fail(c)) == {"a_m": None, "n": 3, "rate": 0.5, "x": [1.0, None]}
    u = units_of({"ue_mae_m": 0.1, "seconds": 2.0, "ips_total": 700, "discard_rate": 0.4, "power_db": -80.0,
                  "nested": {"heading_rmse_deg": 1.2, "flag": True, "name": "x"}})
    assert u == {"ue_mae_m": "m", "seconds": "s", "ips_total": "count", "discard_rate": "1", "power_db": "dB",
                 "nested.heading_rmse_deg": "deg"}
    d = describe({"ue_mae_m": 0.1})
    assert d["schema"] == SCHEMA and "provenance" not in d and d["units"] == {"ue_mae_m": "m"}


def test_command_outputs_parse_strictly_and_carry_provenance(tmp_path, monkeypatch):
    monkeypatch.setenv("RADIOMAP_NO_3D", "1")
    out = tmp_path / "slam"
    assert main(["reproduce", "snapshot-filter", "-o", str(out), "--seeds", "2", "--repeats", "1",
                 "--no-progress"]) == 0
    res = _strict(out / "results.json")
    assert res["schema"] == SCHEMA
    prov = res["provenance"]
    assert prov["command"].startswith("radiomap reproduce snapshot-filter -o ") and prov["seeds"] == {"seed": 0}
    assert prov["radiomap_version"] and prov["arguments"]["seeds"] == 2
    assert res["units"] and all(isinstance(v, str) for v in res["units"].values())
    _strict(out / "timings.json")
    for f in out.rglob("*.json"):
        _strict(f)
