"""Monte Carlo and dataset sweeps: independent runs as Dask tasks, stored one file per run, resumable.

``run_sweep(fn, run_ids, out_dir)`` calls ``fn(run_id)`` for every id that has no stored result in
``out_dir`` yet, on a ``dask.distributed`` cluster (a :class:`~distributed.LocalCluster` with
``n_workers`` single-threaded worker processes by default, or the scheduler at ``scheduler=ADDRESS``),
with a tqdm progress bar. Each result is pickled to ``out_dir/run_<id>.pkl`` by the client *as soon
as it arrives* (atomically: temporary file, then rename), so an interrupted sweep (Ctrl-C, a killed
job, a crashed worker) loses only the runs in flight, and the next call skips every finished run.

``fn`` must be picklable (a module-level function or a :func:`functools.partial` of one) and
deterministic in its run id (derive seeds from it). ``scheduler="sync"`` runs everything
in-process, one run after the other (for debugging and tiny sweeps), with the same storage.

File layout: ``out_dir/run_<id>.pkl`` holds ``{"run_id": id, "result": result, "seconds": s}``.
"""
from __future__ import annotations

import logging
import os
import pickle
import re
import time
from pathlib import Path
from typing import Any, Callable, Iterable

from .io import atomic_write_bytes

__all__ = ["run_sweep", "run_path", "load_run", "finished_runs", "SweepError"]

log = logging.getLogger(__name__)


class SweepError(RuntimeError):
    """Some runs raised; the others are stored. ``failures`` maps run id -> error text."""

    def __init__(self, failures: dict):
        self.failures = failures
        first = next(iter(failures.items()))
        super().__init__(f"{len(failures)} run(s) failed (finished runs are stored; rerun to retry them); "
                         f"first: run {first[0]!r}: {first[1]}")


def _check_id(run_id) -> str:
    s = str(run_id)
    if not re.fullmatch(r"[A-Za-z0-9_.\-]+", s):
        raise ValueError(f"run ids must be ints or strings of letters, digits, '_', '-', '.'; got {run_id!r}")
    return f"{run_id:06d}" if isinstance(run_id, int) else s


def run_path(out_dir: str | os.PathLike, run_id) -> Path:
    """The file that stores run ``run_id``."""
    return Path(out_dir) / f"run_{_check_id(run_id)}.pkl"


def load_run(out_dir: str | os.PathLike, run_id) -> Any:
    """The stored result of one run (raises ValueError if it is missing or unreadable)."""
    p = run_path(out_dir, run_id)
    try:
        with open(p, "rb") as fh:
            rec = pickle.load(fh)
        return rec["result"]
    except FileNotFoundError:
        raise ValueError(f"{p}: run {run_id!r} has no stored result") from None
    except Exception as e:  # truncated or foreign file
        raise ValueError(f"{p}: unreadable run file: {e}") from None


def finished_runs(out_dir: str | os.PathLike, run_ids: Iterable) -> list:
    """The ids among ``run_ids`` whose stored result loads."""
    done = []
    for r in run_ids:
        try:
            load_run(out_dir, r)
            done.append(r)
        except ValueError:
            pass
    return done


def _timed(fn: Callable, run_id) -> tuple[Any, float]:
    t0 = time.perf_counter()
    res = fn(run_id)
    return res, time.perf_counter() - t0


def _store(out_dir: Path, run_id, result: Any, seconds: float) -> None:
    atomic_write_bytes(run_path(out_dir, run_id),
                       pickle.dumps({"run_id": run_id, "result": result, "seconds": seconds}, protocol=5))


def _bar(total: int, initial: int, desc: str, progress: bool):
    from tqdm.auto import tqdm

    return tqdm(total=total, initial=initial, desc=desc, unit="run", disable=not progress, leave=False)


def run_sweep(fn: Callable[[Any], Any], run_ids: Iterable, out_dir: str | os.PathLike, scheduler: str | None = None,
              n_workers: int = 2, progress: bool = True, desc: str = "sweep") -> list:
    """Run ``fn(run_id)`` for every id without a stored result; return all results in ``run_ids`` order.

    Parameters
    ----------
    fn : callable
        ``fn(run_id) -> result`` (picklable result).
    run_ids : iterable of int or str
        Distinct run ids (letters, digits, ``_-.``).
    out_dir : path
        Folder of the per-run files (created).
    scheduler : str, optional
        ``None``: a LocalCluster with ``n_workers`` single-threaded processes (closed afterwards);
        an address such as ``"tcp://10.0.0.5:8786"``: that cluster's scheduler; ``"sync"``: in-process.
    n_workers : int
        Workers of the local cluster.
    progress : bool
        Show a tqdm bar.

    Returns
    -------
    list
        One result per run id.

    Raises
    ------
    SweepError
        When runs raised (the others are stored; a rerun retries only the failed ones).
    """
    ids = list(run_ids)
    names = [_check_id(r) for r in ids]
    if len(set(names)) != len(names):
        raise ValueError(f"run ids must be distinct; got {len(ids)} ids with {len(set(names))} distinct names")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    done = set(finished_runs(out, ids))
    todo = [r for r in ids if r not in done]
    log.info("sweep %s: %d runs, %d already stored, %d to run", out, len(ids), len(done), len(todo))
    failures: dict = {}
    if todo:
        if scheduler == "sync":
            with _bar(len(ids), len(done), desc, progress) as bar:
                for r in todo:
                    try:
                        res, s = _timed(fn, r)
                    except Exception as e:  # keep going; report at the end
                        failures[r] = f"{type(e).__name__}: {e}"
                        log.error("run %r failed: %s", r, failures[r], exc_info=True)
                    else:
                        _store(out, r, res, s)
                    bar.update(1)
        else:
            if int(n_workers) < 1:
                raise ValueError(f"n_workers must be >= 1; got {n_workers}")
            _run_dask(fn, todo, out, scheduler, int(n_workers), progress, desc, len(ids), len(done), failures)
    if failures:
        raise SweepError(failures)
    return [load_run(out, r) for r in ids]


def _run_dask(fn, todo, out, scheduler, n_workers, progress, desc, total, initial, failures) -> None:
    from distributed import Client, LocalCluster, as_completed

    cluster = None
    if scheduler is None:
        cluster = LocalCluster(n_workers=n_workers, threads_per_worker=1, processes=True, dashboard_address=None)
        client = Client(cluster)
    else:
        client = Client(scheduler)
    try:
        futures = {client.submit(_timed, fn, r, pure=False, key=f"run-{_check_id(r)}-{time.time_ns()}"): r
                   for r in todo}
        with _bar(total, initial, desc, progress) as bar:
            for fut in as_completed(list(futures)):
                r = futures[fut]
                try:
                    res, s = fut.result()
                except Exception as e:
                    failures[r] = f"{type(e).__name__}: {e}"
                    log.error("run %r failed: %s", r, failures[r])
                else:
                    _store(out, r, res, s)
                bar.update(1)
                fut.release()
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
