"""Monte Carlo and dataset sweeps: independent runs as Dask tasks, stored one file per run, resumable.

``run_sweep(fn, run_ids, out_dir)`` calls ``fn(run_id)`` for every id that has no stored result in
``out_dir`` yet, on a ``dask.distributed`` cluster (a :class:`~distributed.LocalCluster` with
``n_workers`` single-threaded worker processes by default, or the scheduler at ``scheduler=ADDRESS``),
with a tqdm progress bar. Each result is stored in ``out_dir/run_<id>.npz`` by the client *as soon
as it arrives* (atomically: temporary file, then rename), so an interrupted sweep (Ctrl-C, a killed
job, a crashed worker) loses only the runs in flight, and the next call skips every finished run
(and removes the temporary files a killed run left behind).

``fn`` must be picklable (a module-level function or a :func:`functools.partial` of one) and
deterministic in its run id (derive seeds from it). ``scheduler="sync"`` runs everything
in-process, one run after the other (for debugging and tiny sweeps), with the same storage.

File layout: ``out_dir/run_<id>.npz`` is a radiomap npz (tag ``radiomap.sweep_run``, no pickle) with
``record``, a JSON text ``{"run_id": id, "result": tree, "sha256": digest}``, and one array ``a<k>`` per numpy array of
the result, which the tree names as ``{"__array__": "a<k>"}``. A dict result's top-level timing entries
(:data:`radiomap.io.TIMING_KEYS`, e.g. ``times_s``) are kept in ``out_dir/timings.json`` with the
run's wall time, not in the record, and merged back by :func:`load_run`. Results must be plain data: None,
bools, ints, floats (non-finite ones too), complex numbers, strings, lists, tuples, dicts and numpy
arrays of numbers, booleans or text (:func:`encode_result`). Timings never go into
the record, so the same sweep gives byte-identical records.
A record whose digest (SHA-256 over the tree and the arrays) does not match is damaged: the run
is computed again, with a warning. Run records of earlier releases (``run_<id>.pkl`` pickles) are refused, never unpickled.
"""
from __future__ import annotations

import json
import logging
import math
import os
import re
import time
from pathlib import Path
from typing import Any, Callable, Iterable

import numpy as np

from .io import TIMING_KEYS, atomic_write_bytes, clean_stale_temps, jsonable, load_npz, save_npz, split_timings

__all__ = ["run_sweep", "run_path", "load_run", "finished_runs", "SweepError", "encode_result", "decode_result",
           "RUN_FORMAT"]

RUN_FORMAT = "radiomap.sweep_run"
"""Format tag of a run record."""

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
    return Path(out_dir) / f"run_{_check_id(run_id)}.npz"


def encode_result(obj: Any) -> tuple[Any, dict[str, np.ndarray]]:
    """A result as a JSON-ready tree and the arrays it names (see the module docstring).

    Raises
    ------
    TypeError
        For anything that is not plain data (an object of another class, an object array).
    """
    arrays: dict[str, np.ndarray] = {}

    def enc(o: Any) -> Any:
        if o is None or isinstance(o, (bool, str)):
            return o
        if isinstance(o, (int, np.integer)) and not isinstance(o, np.bool_):
            return int(o)
        if isinstance(o, (float, np.floating)):
            f = float(o)
            return f if math.isfinite(f) else {"__float__": repr(f)}
        if isinstance(o, (complex, np.complexfloating)):
            return {"__complex__": [enc(o.real), enc(o.imag)]}
        if isinstance(o, (np.ndarray, np.bool_)):
            a = np.asarray(o)
            if a.dtype.kind not in "biufcUS":
                raise TypeError(f"run results may hold arrays of numbers, booleans or text; got dtype {a.dtype}")
            name = f"a{len(arrays)}"
            arrays[name] = a
            return {"__array__": name}
        if isinstance(o, tuple):
            return {"__tuple__": [enc(x) for x in o]}
        if isinstance(o, list):
            return [enc(x) for x in o]
        if isinstance(o, dict):
            return {"__dict__": [[enc(k), enc(v)] for k, v in o.items()]}
        raise TypeError(f"run results must be plain data (numbers, strings, lists, tuples, dicts, numpy arrays); "
                        f"got {type(o).__module__}.{type(o).__name__}")

    return enc(obj), arrays


def decode_result(tree: Any, arrays: dict[str, np.ndarray], where: str = "run record") -> Any:
    """The inverse of :func:`encode_result`; raises ValueError on a malformed tree."""
    used: set[str] = set()

    def dec(o: Any, depth: int = 0) -> Any:
        if depth > 100:
            raise ValueError(f"{where}: result nested deeper than 100 levels")
        if o is None or isinstance(o, (bool, int, float, str)):
            return o
        if isinstance(o, list):
            return [dec(x, depth + 1) for x in o]
        if isinstance(o, dict) and len(o) == 1:
            (tag, v), = o.items()
            if tag == "__array__" and isinstance(v, str) and v in arrays:
                used.add(v)
                return arrays[v]
            if tag == "__float__" and v in ("nan", "inf", "-inf"):
                return float(v)
            if tag == "__complex__" and isinstance(v, list) and len(v) == 2:
                re_, im = (dec(x, depth + 1) for x in v)
                if isinstance(re_, (int, float)) and isinstance(im, (int, float)):
                    return complex(re_, im)
            if tag == "__tuple__" and isinstance(v, list):
                return tuple(dec(x, depth + 1) for x in v)
            if tag == "__dict__" and isinstance(v, list) and all(isinstance(kv, list) and len(kv) == 2 for kv in v):
                out = {}
                for k, x in v:
                    k = dec(k, depth + 1)
                    if not isinstance(k, (str, int, float, bool, tuple, type(None))):
                        raise ValueError(f"{where}: dict key of type {type(k).__name__}")
                    out[k] = dec(x, depth + 1)
                return out
        raise ValueError(f"{where}: malformed result node {json.dumps(o)[:80]}")

    return dec(tree)


def _digest(tree_json: str, arrays: dict[str, np.ndarray]) -> str:
    """SHA-256 over the record's JSON tree and every array's name, dtype, shape and bytes."""
    import hashlib

    h = hashlib.sha256(tree_json.encode())
    for k in sorted(arrays):
        a = np.ascontiguousarray(arrays[k])
        h.update(f"|{k}|{a.dtype.str}|{a.shape}|".encode())
        h.update(a.tobytes())
    return h.hexdigest()


def _old_pickles(out_dir: Path) -> list[Path]:
    return sorted(out_dir.glob("run_*.pkl")) if out_dir.is_dir() else []


def load_run(out_dir: str | os.PathLike, run_id) -> Any:
    """The stored result of one run (raises ValueError if it is missing, unreadable or malformed)."""
    p = run_path(out_dir, run_id)
    if not p.exists():
        old = p.with_suffix(".pkl")
        if old.exists():
            raise ValueError(f"{old}: an old pickled run record; radiomap does not unpickle files: delete it "
                             "(and the other run_*.pkl files) to recompute those runs")
        raise ValueError(f"{p}: run {run_id!r} has no stored result")
    d = load_npz(p, RUN_FORMAT, required=("record",))
    rec = d.pop("record")
    try:
        tree = json.loads(str(rec)) if rec.ndim == 0 and rec.dtype.kind == "U" else None
    except json.JSONDecodeError as e:
        raise ValueError(f"{p}: record is not valid JSON: {e}") from None
    if not isinstance(tree, dict) or "result" not in tree or tree.get("run_id") != run_id or "sha256" not in tree:
        raise ValueError(f"{p}: record must be a JSON object with run_id {run_id!r}, a result and its sha256; got "
                         f"{str(rec)[:80]!r}")
    if _digest(json.dumps(tree["result"], sort_keys=True), d) != tree["sha256"]:
        raise ValueError(f"{p}: record does not match its sha256 (a damaged or edited file)")
    res = decode_result(tree["result"], d, str(p))
    if isinstance(res, dict):  # the run's timings live in timings.json (see the module docstring)
        for k, v in _timings_of(out_dir, run_id).items():
            res.setdefault(k, v)
    return res


def finished_runs(out_dir: str | os.PathLike, run_ids: Iterable) -> list:
    """The ids among ``run_ids`` whose stored result loads."""
    done = []
    for r in run_ids:
        try:
            load_run(out_dir, r)
            done.append(r)
        except ValueError as e:
            if run_path(out_dir, r).exists():
                log.warning("%s; the run is computed again", e)
    return done


def _timed(fn: Callable, run_id) -> tuple[Any, float]:
    t0 = time.perf_counter()
    res = fn(run_id)
    return res, time.perf_counter() - t0


def _store(out_dir: Path, run_id, result: Any, seconds: float) -> None:
    result, timings_of_run = split_timings(result)
    tree, arrays = encode_result(result)
    digest = _digest(json.dumps(tree, sort_keys=True), arrays)
    arrays["record"] = np.array(json.dumps({"run_id": run_id, "result": tree, "sha256": digest}, sort_keys=True,
                                           allow_nan=False))
    save_npz(run_path(out_dir, run_id), RUN_FORMAT, arrays)
    tf = out_dir / "timings.json"
    try:
        timings = json.loads(tf.read_text()) if tf.exists() else {}
        if not isinstance(timings, dict):
            timings = {}
    except (OSError, ValueError):
        timings = {}
    timings[_check_id(run_id)] = jsonable({"seconds": float(seconds), **timings_of_run})
    atomic_write_bytes(tf, (json.dumps(dict(sorted(timings.items())), indent=1) + "\n").encode())


def _timings_of(out_dir: Path, run_id) -> dict:
    try:
        t = json.loads((Path(out_dir) / "timings.json").read_text()).get(_check_id(run_id), {})
        return {k: v for k, v in t.items() if k in TIMING_KEYS} if isinstance(t, dict) else {}
    except (OSError, ValueError, AttributeError):
        return {}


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
    clean_stale_temps(out)
    old = _old_pickles(out)
    if old:
        raise ValueError(f"{old[0]}: {len(old)} old pickled run record(s) in {out}; radiomap does not unpickle files: "
                         "delete the run_*.pkl files to recompute those runs")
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
    from distributed import as_completed

    from .blas import dask_client

    with dask_client(scheduler, n_workers) as client:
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
