"""The documentation site builds without a warning, and every example in examples/ runs (small settings)."""
from __future__ import annotations

import importlib.util
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = sorted(p for p in (ROOT / "examples").glob("*.py") if not p.name.startswith("_"))


def _load(path: Path):
    spec = importlib.util.spec_from_file_location(f"example_{path.stem}", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.mark.parametrize("path", EXAMPLES, ids=[p.stem for p in EXAMPLES])
def test_example_runs(path, tmp_path, capsys, monkeypatch):
    monkeypatch.setenv("RADIOMAP_NO_3D", "1")
    mod = _load(path)
    result = mod.main(tmp_path, small=True)
    assert result is not None
    out = capsys.readouterr().out
    assert out.strip(), f"{path.name} printed nothing"


def test_every_example_has_a_task_page():
    pages = "\n".join(p.read_text() for p in (ROOT / "docs" / "pages" / "tasks").glob("*.md"))
    missing = [p.name for p in EXAMPLES if f'"examples/{p.name}"' not in pages]
    assert not missing, f"examples without a task page: {missing}"


def test_docs_build_strict(tmp_path):
    pytest.importorskip("mkdocs")  # the dev extra installs it (tools/setup.sh); CI runs this test
    cp = subprocess.run([sys.executable, "-m", "mkdocs", "build", "--strict", "-f", str(ROOT / "docs" / "mkdocs.yml"),
                         "-d", str(tmp_path / "site")], capture_output=True, text=True, timeout=600)
    assert cp.returncode == 0, cp.stdout[-4000:] + cp.stderr[-4000:]
    assert (tmp_path / "site" / "reference" / "mapping" / "index.html").read_text().count("RadioCloud") > 5
