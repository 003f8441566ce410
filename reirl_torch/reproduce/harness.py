"""The skeleton the reproductions share: records, seeds, resumable results, tables and figures written once.

A reproduction is a grid of runs, one record (a plain dict) per run. A domain supplies only

* its runs: ``run_one(key) -> record`` for every key of the grid (e.g. ``(task, method, seed)``), seeded from
  the key alone, so that a record depends on nothing but its key and the run's settings;
* its metric: ``summarize(records)``, the table written with the records;
* its figure: ``plot(records, path)``, drawn once at the end.

The harness writes ``results.json`` after every record, atomically ({header..., "records", "summary"}), skips
the keys a previous run with the same settings already finished (an interrupted reproduction resumes where
it stopped), and draws the figure once. ``reirl_torch.reproduce.control`` and ``.locomotion`` run on it;
``.tabular`` writes its files through it; ``.ball_in_cup`` keeps its own loop for now.

Example:
    >>> import tempfile, pathlib
    >>> out = pathlib.Path(tempfile.mkdtemp()) / "results.json"
    >>> runs = []
    >>> def run_one(key):
    ...     runs.append(key)
    ...     return {"method": key[0], "seed": key[1], "score": float(key[1])}
    >>> grid = [("a", 0), ("a", 1)]
    >>> key = lambda r: (r["method"], r["seed"])
    >>> summary = lambda rs: {"mean": sum(r["score"] for r in rs) / len(rs)}
    >>> len(run_grid(grid, run_one, out, key_of=key, summarize=summary, header={"budget": 1}))
    2
    >>> len(run_grid(grid + [("a", 2)], run_one, out, key_of=key, summarize=summary, header={"budget": 1})), runs
    (3, [('a', 0), ('a', 1), ('a', 2)])
"""

from __future__ import annotations

import json
from collections.abc import Callable, Hashable, Iterable
from pathlib import Path
from typing import Any

__all__ = ["finished_records", "write_records", "write_json", "run_grid"]


def finished_records(path: Path, **settings: Any) -> list[dict]:
    """The records of an earlier harness run in ``path`` (a ``results.json``) if it ran with ``settings``, else none.

    A rerun skips those (a record depends only on its own (task, method, seed) and the settings).
    """
    if path.is_file():
        old = json.loads(path.read_text())
        if all(old.get(k) == v for k, v in settings.items()):
            return old.get("records", [])
    return []


def write_json(path: Path, payload: Any, **dump_kwargs: Any) -> Path:
    """Write ``payload`` as JSON to ``path`` atomically (a temp file beside it, then ``replace``)."""
    path = Path(path)
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(json.dumps(payload, **dump_kwargs))
    tmp.replace(path)
    return path


def write_records(path: Path, records: list[dict], summary: Any = None, **header: Any) -> None:
    """Write ``header`` + ``records`` + ``summary`` to ``path``, atomically (temp file, replace)."""
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps({**header, "records": records, "summary": summary}, indent=1, default=str))
    tmp.replace(path)


def run_grid(
    keys: Iterable[Hashable],
    run_one: Callable[[Any], dict],
    path: Path,
    *,
    key_of: Callable[[dict], Hashable],
    summarize: Callable[[list[dict]], Any],
    header: dict[str, Any] | None = None,
    resume_settings: dict[str, Any] | None = None,
    records: list[dict] | None = None,
    skip: Callable[[Any], Hashable] | None = None,
    on_record: Callable[[Any, dict], None] | None = None,
) -> list[dict]:
    """Run every key of the grid not already finished; write ``path`` after each record.

    Args:
        keys: the grid, in run order.
        run_one: ``run_one(key) -> record``.
        path: the ``results.json``.
        key_of: a record's key (what ``skip(key)`` is compared with).
        summarize: the domain's table of the records, written with them.
        header: written with the records (the settings a record depends on).
        resume_settings: finished records are kept only from a file written with these header values
            (default: ``header``).
        records: the finished records to start from (default: :func:`finished_records` of ``path``).
        skip: the key a grid entry's record will carry (default: the entry itself).
        on_record: called with (key, record) after each run (progress lines).

    Returns:
        every record: the finished ones, then the new ones.
    """
    header = dict(header or {})
    if records is None:
        records = finished_records(path, **(header if resume_settings is None else resume_settings))
    records = list(records)
    done = {key_of(r) for r in records}
    for key in keys:
        if (key if skip is None else skip(key)) in done:
            continue
        rec = run_one(key)
        records.append(rec)
        if on_record is not None:
            on_record(key, rec)
        write_records(path, records, summarize(records), **header)
    return records
