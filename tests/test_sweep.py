import os
import signal
import subprocess
import sys
import textwrap
import time
from functools import partial
from pathlib import Path

import pytest

from radiomap.sweep import SweepError, finished_runs, load_run, run_path, run_sweep


def square(run_id, marker_dir, fail=()):
    Path(marker_dir, f"{run_id}.{os.getpid()}.{time.time_ns()}").touch()
    if run_id in fail:
        raise RuntimeError(f"run {run_id} broke")
    return {"id": run_id, "sq": run_id * run_id}


def _calls(marker_dir, run_id):
    return len(list(Path(marker_dir).glob(f"{run_id}.*")))


def test_sync_sweep_resumes_after_failures(tmp_path):
    marks = tmp_path / "marks"
    marks.mkdir()
    with pytest.raises(SweepError) as e:
        run_sweep(partial(square, marker_dir=marks, fail=(3, 5)), range(8), tmp_path / "out", scheduler="sync",
                  progress=False)
    assert set(e.value.failures) == {3, 5}
    assert finished_runs(tmp_path / "out", range(8)) == [0, 1, 2, 4, 6, 7]
    res = run_sweep(partial(square, marker_dir=marks), range(8), tmp_path / "out", scheduler="sync", progress=False)
    assert [r["sq"] for r in res] == [i * i for i in range(8)]
    assert all(_calls(marks, i) == 1 for i in (0, 1, 2, 4, 6, 7))
    assert _calls(marks, 3) == 2 and _calls(marks, 5) == 2


def test_corrupt_run_file_is_redone_and_bad_ids(tmp_path):
    marks = tmp_path / "m"
    marks.mkdir()
    run_sweep(partial(square, marker_dir=marks), [1, 2], tmp_path / "o", scheduler="sync", progress=False)
    run_path(tmp_path / "o", 2).write_bytes(b"truncated")
    with pytest.raises(ValueError, match="not a readable npz"):
        load_run(tmp_path / "o", 2)
    run_sweep(partial(square, marker_dir=marks), [1, 2], tmp_path / "o", scheduler="sync", progress=False)
    assert _calls(marks, 1) == 1 and _calls(marks, 2) == 2
    with pytest.raises(ValueError, match="distinct"):
        run_sweep(square, [1, 1], tmp_path / "o", scheduler="sync")
    with pytest.raises(ValueError, match="run ids"):
        run_sweep(square, ["a/b"], tmp_path / "o", scheduler="sync")


SCRIPT = textwrap.dedent("""
    import sys, time
    from functools import partial
    from pathlib import Path
    sys.path.insert(0, {tests!r})
    from test_sweep import square
    from radiomap.sweep import run_sweep

    def slow(run_id, marker_dir):
        time.sleep(0.4)
        return square(run_id, marker_dir)

    if __name__ == "__main__":
        run_sweep(partial(slow, marker_dir={marks!r}), range(12), {out!r}, n_workers=2, progress=False)
""")


def test_dask_sweep_interrupted_then_resumed(tmp_path):
    marks, out = tmp_path / "marks", tmp_path / "out"
    marks.mkdir()
    script = tmp_path / "run.py"
    script.write_text(SCRIPT.format(tests=str(Path(__file__).parent), marks=str(marks), out=str(out)))
    env = dict(os.environ, PYTHONPATH=str(Path(__file__).parents[1]))
    proc = subprocess.Popen([sys.executable, str(script)], env=env, start_new_session=True,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        t0 = time.time()
        while len(finished_runs(out, range(12))) < 3 and time.time() - t0 < 60:
            time.sleep(0.05)
    finally:
        os.killpg(proc.pid, signal.SIGKILL)  # interrupt the whole sweep (client and workers)
        proc.wait()
    before = finished_runs(out, range(12))
    assert 3 <= len(before) < 12
    sys.path.insert(0, str(Path(__file__).parent))
    res = run_sweep(partial(square, marker_dir=marks), range(12), out, n_workers=2, progress=False)
    assert [r["sq"] for r in res] == [i * i for i in range(12)]
    assert all(_calls(marks, i) == 1 for i in before)  # finished runs were not redone
    assert all(_calls(marks, i) >= 1 for i in range(12))
