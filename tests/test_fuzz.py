"""A short run of tools/fuzz.py (the long one: `python tools/fuzz.py --cases 10000`): every loader, each case
through its command, no traceback, abort, unclear error, silently accepted garbage or over-limit case."""
import importlib.util
import sys
from pathlib import Path

import numpy as np


def _load():
    p = Path(__file__).resolve().parents[1] / "tools" / "fuzz.py"
    spec = importlib.util.spec_from_file_location("radiomap_fuzz", p)
    mod = importlib.util.module_from_spec(spec)
    sys.modules["radiomap_fuzz"] = mod  # dataclasses look their module up
    spec.loader.exec_module(mod)
    return mod


def test_mutations_are_seeded_and_change_the_file(tmp_path):
    fz = _load()
    f = tmp_path / "a.toml"
    outs = []
    for _ in range(2):
        f.write_text("[trace]\nmax_order = 2\nchunk = 1000000\n")
        fz.mutate_file(f, np.random.default_rng([7, 3]))
        outs.append(f.read_bytes())
    assert outs[0] == outs[1]
    changed = 0
    for i in range(20):
        f.write_text("[trace]\nmax_order = 2\nchunk = 1000000\n")
        fz.mutate_file(f, np.random.default_rng([0, i]))
        changed += f.read_text(errors="replace") != "[trace]\nmax_order = 2\nchunk = 1000000\n"
    assert changed >= 18


def test_classification():
    fz = _load()
    assert fz.classify(2, 0, False, "radiomap map: error: /x/c.ply: truncated\n", ["/x/c.ply"], False, [])[0] == \
        "clear error"
    assert fz.classify(2, 0, False, "radiomap map: error: something\n", ["/x/c.ply"], False, [])[0] == "unclear error"
    assert fz.classify(1, 0, False, "Traceback (most recent call last):\n  ...\nKeyError: 'x'\n", [], False,
                       [])[0] == "traceback"
    assert fz.classify(None, 6, False, "", [], False, [])[0] == "abort"
    assert fz.classify(None, 9, True, "", [], False, [])[0] == "over limit"
    assert fz.classify(0, 0, False, "", [], False, ["p.npz:gain"])[0] == "garbage"
    assert fz.classify(0, 0, False, "", [], True, [])[0] == "garbage"
    assert fz.classify(0, 0, False, "", [], False, [])[0] == "accepted"


def test_short_fuzz_run_over_every_loader(tmp_path):
    fz = _load()
    table = fz.fuzz(56, seed=12, time_limit=60, memory_limit_gb=2, workdir=tmp_path, failures=tmp_path / "f.jsonl",
                    progress=False)
    assert len(table) == 14 and all(row["cases"] == 4 for row in table.values())
    bad = {name: {c: row[c] for c in ("traceback", "unclear error", "garbage", "over limit", "abort") if row[c]}
           for name, row in table.items()}
    bad = {k: v for k, v in bad.items() if v}
    assert not bad, (bad, (tmp_path / "f.jsonl").read_text()[:3000])
    assert sum(row["clear error"] for row in table.values()) >= 20
