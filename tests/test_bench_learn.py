"""tools/bench_learn.py runs on the cpu preset and prints a consistent row."""
import importlib.util
from pathlib import Path

import pytest


def _load():
    p = Path(__file__).resolve().parents[1] / "tools" / "bench_learn.py"
    spec = importlib.util.spec_from_file_location("bench_learn", p)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_bench_learn_cpu_row(capsys):
    mod = _load()
    row = mod._time_preset("cpu", steps=1, threads=1)
    assert row["batch"] == 16 and row["params"] > 1000 and row["examples_per_s"] == pytest.approx(16 / row["s_per_step"])
    assert mod.main(["--presets", "cpu", "--steps", "1", "--examples", "160", "--threads", "1"]) == 0
    out = capsys.readouterr().out
    line = [ln for ln in out.splitlines() if ln.startswith("cpu ")]
    assert len(line) == 1 and line[0].rstrip().endswith("1.0x")
    with pytest.raises(SystemExit):
        mod.main(["--steps", "0"])


def test_bench_learn_batch_size_override():
    mod = _load()
    row = mod._time_preset("cpu", steps=1, threads=1, batch=4)
    assert row["batch"] == 4 and row["examples_per_s"] == pytest.approx(4 / row["s_per_step"])
    with pytest.raises(SystemExit):
        mod.main(["--batch-size", "-1"])
