"""radiomap.blas: both bundled OpenBLAS libraries (numpy's, scipy's) are set inside blas_threads and restored."""
import pytest

from radiomap.blas import _all_thread_functions, blas_threads, openblas_thread_functions


def test_blas_threads_sets_and_restores_every_openblas():
    libs = _all_thread_functions()
    if not libs:
        pytest.skip("no bundled OpenBLAS found (not a wheel install)")
    assert openblas_thread_functions() in libs
    before = [get() for get, _ in libs]
    with blas_threads(1):
        assert [get() for get, _ in libs] == [1] * len(libs)
        with blas_threads(1):
            pass
        assert [get() for get, _ in libs] == [1] * len(libs)
    assert [get() for get, _ in libs] == before


def _worker_env(_run_id):
    import os

    return {"trim": os.environ.get("MALLOC_TRIM_THRESHOLD_", ""), "blas": os.environ.get("OPENBLAS_NUM_THREADS", "")}


def test_local_dask_workers_single_threaded_blas_without_malloc_trim(tmp_path):
    """Regression: Dask's MALLOC_TRIM_THRESHOLD_=65536 in the sweep's workers cost the pilot-based runs 25 % in
    system time; the workers keep single-threaded OpenBLAS and lose only that variable."""
    from radiomap.blas import dask_worker_environ
    from radiomap.sweep import run_sweep

    env = dask_worker_environ()
    assert "MALLOC_TRIM_THRESHOLD_" not in env and env.get("OPENBLAS_NUM_THREADS") == "1"
    got = run_sweep(_worker_env, [0, 1], tmp_path / "s", n_workers=2, progress=False)
    assert [(g["trim"], g["blas"]) for g in got] == [("", "1")] * 2


def test_dask_client_local_cluster_closed_and_checked():
    """The shared client of the sweep and the tiled DBSCAN: a local cluster's workers get the single-threaded
    BLAS environment, the cluster is closed on exit, and a worker count below 1 is refused before starting."""
    import pytest

    from radiomap.blas import dask_client

    with pytest.raises(ValueError, match="n_workers must be >= 1; got 0"):
        with dask_client(None, 0):
            pass
    with dask_client("local", 1) as client:
        env = client.submit(_worker_env, 0, pure=False).result()
        assert env == {"trim": "", "blas": "1"}
    assert client.status == "closed"
