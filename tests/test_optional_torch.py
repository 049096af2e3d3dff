"""torch is optional (the ``learn`` extra): the core imports and runs without it, and the learned commands say
how to install it. A child process blocks ``import torch`` to stand for an environment without it."""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
BLOCK = "import sys; sys.modules['torch'] = None\n"


def _run(code: str, cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", BLOCK + code], capture_output=True, text=True, cwd=cwd, timeout=300)


def test_core_runs_without_torch(tmp_path):
    cp = _run("import radiomap as rm\n"
              f"s = rm.Scene.load({str(ROOT / 'scenes' / 'two_buildings')!r})\n"
              "p = rm.trace(s, max_order=1)\n"
              "import radiomap.learning, radiomap.mapping, radiomap.slam, radiomap.estimation\n"
              "print(len(p), 'torch' in sys.modules and sys.modules['torch'] is not None)", tmp_path)
    assert cp.returncode == 0, cp.stderr
    n, has_torch = cp.stdout.split()
    assert int(n) > 0 and has_torch == "False"


def test_learn_commands_say_what_to_install(tmp_path):
    main = "from radiomap.cli import main\n"
    cp = _run(main + "sys.exit(main(['learn', 'train', '--help']))", tmp_path)
    assert cp.returncode == 0 and "usage" in cp.stdout
    ds = tmp_path / "d.npz"
    cp = _run(main + f"sys.exit(main(['learn', 'dataset', {str(ROOT / 'scenes' / 'two_buildings')!r}, '-o', "
                     f"{str(ds)!r}, '-n', '4', '--workers', '1']))", tmp_path)
    assert cp.returncode == 0, cp.stderr  # making a data set needs no torch
    cp = _run(main + f"sys.exit(main(['learn', 'train', {str(ds)!r}, '-o', {str(tmp_path / 'm.pt')!r}, "
                     f"'--preset', 'tiny', '--epochs', '1']))", tmp_path)
    assert cp.returncode == 2
    assert "radiomap[learn]" in cp.stderr and "Traceback" not in cp.stderr, cp.stderr
