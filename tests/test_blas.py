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
