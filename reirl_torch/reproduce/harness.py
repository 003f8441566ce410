"""The skeleton the reproductions share: records, seeds, resumable results, tables and figures written once.

A reproduction is a grid of runs, one record (a plain dict) per run. A domain supplies only

* its runs: ``run_one(key) -> record`` for every key of the grid (e.g. ``(task, method, seed)``), seeded from
  the key alone, so that a record depends on nothing but its key and the run's settings;
* its metric: ``summarize(records)``, the table written with the records;
* its figure: the panels it draws on the axes of :func:`figure` (one panel per task or metric), saved once
  at the end.

The harness owns everything around them:

* **records and resumable results** (:func:`run_grid`): ``results.json`` is written after every record (or
  group of records: ``run_one`` may return a list), atomically, and a rerun skips the keys a previous run
  with the same settings already finished, so an interrupted reproduction resumes where it stopped. The
  file is ``{header..., "records", "summary"}`` (:func:`write_records`), or what the domain's ``write``
  writes (the tabular reproduction keeps its plain list of records).
* **seeds** (:func:`derive_seed`): a run's seeds are a hash of (the domain's tag, the base seed, the run, the
  stream, N), so a record depends only on its own key, never on which other keys are in the grid.
* **tables** (:func:`mean_std`, :func:`group_stats`, :func:`markdown_table`, :func:`write_table`): mean and
  sample standard deviation over the seeds of the fits that are results (a failed fit, ``status != "ok"``, is
  left out and counted), as markdown written beside ``results.json``.
* **figures** (:func:`figure`): the Agg backend, the panel grid, the saving and the closing.

``reirl_torch.reproduce.ball_in_cup``, ``.control``, ``.locomotion`` and ``.tabular`` run on it
(``docs/architecture.md`` says how a reproduction plugs in).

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

import contextlib
import hashlib
import json
import os
import statistics
from collections import defaultdict
from collections.abc import Callable, Hashable, Iterable, Iterator, Sequence
from pathlib import Path
from typing import Any

__all__ = [
    "finished_records", "read_results", "claim_out", "out_choice", "OUT_CHOICES", "write_records", "write_json", "shared_writer", "run_grid", "derive_seed", "mean_std", "group_stats",
    "markdown_table", "markdown_row", "write_table", "is_result", "figure", "iqm", "iqm_interval",
]


def read_results(path: Path, expect: type | None = None) -> Any:
    """``results.json`` (or ``meta.json``) parsed, or None when there is no file.

    Raises:
        UserError: naming the file when it is not readable JSON (truncated by a full disk or a kill), or
            does not hold an ``expect`` (a list of records, a dict of settings).
    """
    from reirl_torch.errors import UserError

    path = Path(path)
    if not path.is_file():
        return None
    try:
        value = json.loads(path.read_text())
    except (OSError, ValueError) as e:
        raise UserError(f"{path} is not readable JSON ({type(e).__name__}: {e}); it was cut short or is not a "
                        "reproduction's file. Move it away (or give --fresh) to start over.") from None
    if expect is not None and not isinstance(value, expect):
        raise UserError(f"{path} holds a JSON {type(value).__name__}, not the {expect.__name__} this reproduction "
                        "writes (another benchmark's file?); give another --out, or --fresh to move it aside.")
    return value


def finished_records(path: Path, **settings: Any) -> list[dict]:
    """The records of an earlier harness run in ``path`` (a ``results.json``) if it ran with ``settings``, else none.

    A rerun skips those (a record depends only on its own (task, method, seed) and the settings).

    Raises:
        UserError: naming the file when it is not readable JSON or not a ``{header..., "records"}`` object.
    """
    from reirl_torch.errors import UserError

    old = read_results(path, expect=dict)
    if old is None:
        return []
    if not isinstance(old.get("records", []), list):
        raise UserError(f"{path}: 'records' must be a list of records; give another --out, or move the file away.")
    if all(old.get(k) == _plain(v) for k, v in settings.items()):
        return old.get("records", [])
    return []


def _plain(value: Any) -> Any:
    """``value`` as JSON gives it back (tuples become lists), so settings compare with a file's header."""
    return json.loads(json.dumps(value, default=str))


OUT_CHOICES = ("resume", "fresh")
"""What ``reirl reproduce --resume`` / ``--fresh`` choose for an ``--out`` folder that already holds a run."""

_out_choice: list[str | None] = [None]


@contextlib.contextmanager
def out_choice(choice: str | None) -> Iterator[None]:
    """Within the block, :func:`claim_out` acts on ``choice``: ``"resume"`` (keep the folder's records; its
    settings must be the new ones), ``"fresh"`` (move the folder's files to ``replaced_<k>/`` and start over)
    or None (resume a run of the same settings, refuse one of other settings)."""
    if choice not in (None, *OUT_CHOICES):
        raise ValueError(f"out_choice: {choice!r} is not one of {OUT_CHOICES} or None.")
    before = _out_choice[0]
    _out_choice[0] = choice
    try:
        yield
    finally:
        _out_choice[0] = before


def claim_out(out: Path, settings: dict[str, Any], *, file: str = "meta.json") -> bool:
    """Check a reproduction's ``out`` folder before anything runs, so that no finished record is lost.

    ``out/<file>`` holds the settings of the run already there (``meta.json``, or the header of
    ``results.json``). When they equal ``settings``, the folder's records are resumed. When they differ, the
    reproduction is refused, naming each differing setting with both values, unless :func:`out_choice` is
    ``"fresh"``: then every file of the folder moves to ``out/replaced_<k>/`` first (nothing is deleted).
    ``"resume"`` refuses a folder with nothing to resume or with other settings.

    Returns:
        whether the folder's records may be kept (False: start over).

    Raises:
        UserError: one line naming ``out``, the settings there and now, and ``--resume`` / ``--fresh``.

    Example:
        >>> import tempfile
        >>> out = Path(tempfile.mkdtemp())
        >>> _ = write_json(out / "meta.json", {"seed": 0})
        >>> claim_out(out, {"seed": 0})
        True
        >>> claim_out(out, {"seed": 1})
        Traceback (most recent call last):
        ...
        reirl_torch.errors.UserError: ...
    """
    from reirl_torch.errors import UserError

    out = Path(out)
    choice = _out_choice[0]
    meta_path, results = out / file, out / "results.json"
    if choice == "fresh":
        if out.is_dir() and any(p.is_file() and not p.name.endswith(".lock") for p in out.iterdir()):
            _move_aside(out)
        return False
    old = read_results(meta_path, expect=dict)
    if old is None and not results.is_file():
        if choice == "resume":
            raise UserError(f"--out {out}: --resume, but the folder holds no run to resume (no {file}); "
                            "leave --resume out to start one.")
        return False
    new = _plain(settings)
    differ = [k for k in new if old.get(k) != new[k]] if old is not None else []
    if old is not None and not differ:
        return True
    if old is None:
        shown = f"{results} without the {file} that says which settings made it"
    else:
        shown = "; ".join(f"{k}: {_short(old.get(k))} there, {_short(new.get(k))} now" for k in differ[:4])
        shown += (f" (and {len(differ) - 4} more)" if len(differ) > 4 else "") + f"; {meta_path}"
    how = ("--resume keeps a folder's records only under its own settings: rerun with those" if choice == "resume"
           else "rerun with the folder's settings to resume it (--resume)")
    raise UserError(f"--out {out} holds a run of other settings ({shown}); {how}, give --fresh to move its "
                    "files to a replaced_<k>/ folder and start over, or another --out. Nothing was changed.")


def _short(value: Any, width: int = 60) -> str:
    text = json.dumps(value, default=str)
    return text if len(text) <= width else text[: width - 3] + "..."


def _move_aside(out: Path) -> Path:
    """Every file of ``out`` (not its folders) into a new ``out/replaced_<k>/`` (reserved with an atomic mkdir)."""
    k = 0
    while True:
        target = out / f"replaced_{k}"
        try:
            target.mkdir()
            break
        except FileExistsError:
            k += 1
    for p in sorted(out.iterdir()):
        if p.is_file() and not p.is_symlink() and not p.name.endswith(".lock"):
            p.replace(target / p.name)
    return target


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


def shared_writer(
    path: Path, *, key_of: Callable[[dict], Hashable], summarize: Callable[[list[dict]], Any], **header: Any,
) -> Callable[[list[dict]], None]:
    """A :func:`run_grid` ``write`` for one ``results.json`` that several processes fill at once (one per seed).

    Each write takes an exclusive lock on ``<path>.lock``, re-reads ``path`` (records written with the same
    ``header`` only, as :func:`finished_records`), keeps the other processes' records, replaces this process's by
    ``key_of``, and writes the union, sorted by key, atomically. Without it, the last process to write would drop
    every record the others wrote since it started. POSIX only (``fcntl``).

    Example:
        >>> import tempfile
        >>> p = Path(tempfile.mkdtemp()) / "results.json"
        >>> a = shared_writer(p, key_of=lambda r: r["seed"], summarize=len, budget=1)
        >>> b = shared_writer(p, key_of=lambda r: r["seed"], summarize=len, budget=1)
        >>> a([{"seed": 0}]); b([{"seed": 1}])
        >>> [r["seed"] for r in finished_records(p, budget=1)]
        [0, 1]
    """
    import fcntl

    from reirl_torch.errors import UserError

    path = Path(path)

    def write(records: list[dict]) -> None:
        fd = _open_lock(path.with_suffix(path.suffix + ".lock"))
        with os.fdopen(fd, "r+b") as lock:
            fcntl.flock(lock, fcntl.LOCK_EX)
            old = read_results(path)
            if old is not None and not (isinstance(old, dict) and all(old.get(k) == _plain(v) for k, v in header.items())):
                other = {k: old.get(k) for k in header} if isinstance(old, dict) else type(old).__name__
                raise UserError(f"{path} holds records written under another header ({_short(other, 120)} there, "
                                f"{_short(_plain(header), 120)} now); they are kept: write to another file, or move it away.")
            mine = {key_of(r) for r in records}
            merged = sorted([r for r in finished_records(path, **header) if key_of(r) not in mine] + list(records),
                            key=key_of)
            write_records(path, merged, summarize(merged), **header)

    return write


def _open_lock(path: Path) -> int:
    """The lock file, opened for reading and writing without truncating it and without following a link
    (``O_NOFOLLOW``): a symlink planted at ``path`` is refused and its target is left as it was."""
    from reirl_torch.errors import UserError

    try:
        return os.open(path, os.O_RDWR | os.O_CREAT | getattr(os, "O_NOFOLLOW", 0) | getattr(os, "O_CLOEXEC", 0), 0o666)
    except OSError as e:
        if os.path.islink(path):
            raise UserError(f"{path} is a symbolic link; the lock file must be a plain file (nothing was written). "
                            "Remove the link.") from None
        raise UserError(f"cannot open the lock file {path} ({e.strerror}); check the folder's permissions.") from None


def derive_seed(tag: str, base: int, run: int, stream: str, n: int | None = None) -> int:
    """A 48-bit seed of stream ``stream`` of run ``run`` (and size ``n``) of base seed ``base``, for domain ``tag``.

    The hash of the five values only: a record seeded from its own key never depends on the rest of the grid.

    Example:
        >>> derive_seed("demo", 0, 1, "samples", 10) == derive_seed("demo", 0, 1, "samples", 10)
        True
        >>> derive_seed("demo", 0, 1, "samples", 10) == derive_seed("demo", 0, 1, "samples", 20)
        False
    """
    digest = hashlib.sha256(f"{tag}|{int(base)}|{int(run)}|{stream}|{n}".encode()).digest()
    return int.from_bytes(digest[:6], "little")


def is_result(record: dict) -> bool:
    """Whether a record counts in the tables: a failed fit (``status`` unbounded / unattained / unconverged) does not."""
    return record.get("status", "ok") == "ok"


def mean_std(values: Sequence[float], ddof: int = 1) -> tuple[float, float]:
    """Mean and standard deviation of the per-seed values of one table cell: the sample std (``ddof=1``; 0 for
    one value), or the population std with ``ddof=0``.

    Example:
        >>> mean_std([1.0, 3.0]), mean_std([1.0, 3.0], ddof=0)
        ((2.0, 1.4142135623730951), (2.0, 1.0))
    """
    values = [float(v) for v in values]
    if ddof not in (0, 1):
        raise ValueError(f"ddof must be 0 (population std) or 1 (sample std), got {ddof!r}.")
    if ddof == 0:
        return statistics.fmean(values), statistics.pstdev(values)
    return statistics.fmean(values), (statistics.stdev(values) if len(values) > 1 else 0.0)


def group_stats(
    records: Iterable[dict], group_of: Callable[[dict], Hashable], value_of: Callable[[dict], Any], ddof: int = 1,
) -> dict[Hashable, tuple[float, float, int]]:
    """``{group: (mean, std, n)}`` of ``value_of(record)`` over the records that are results (:func:`is_result`)
    and have a value (not None), grouped by ``group_of`` (e.g. (method, N)), in order of first appearance;
    ``ddof`` as in :func:`mean_std`.

    Example:
        >>> rs = [{"m": "a", "v": 1.0}, {"m": "a", "v": 3.0}, {"m": "a", "v": 9.0, "status": "unbounded"}]
        >>> group_stats(rs, lambda r: r["m"], lambda r: r["v"])
        {'a': (2.0, 1.4142135623730951, 2)}
    """
    groups: dict[Hashable, list[float]] = defaultdict(list)
    for r in records:
        v = value_of(r)
        if v is not None and is_result(r):
            groups[group_of(r)].append(v)
    return {k: (*mean_std(v, ddof), len(v)) for k, v in groups.items()}


def iqm(values: Sequence[float]) -> float:
    """Interquartile mean: the mean of the values left after cutting ``int(0.25 n)`` from each end (``rliable``'s
    aggregate, ``scipy.stats.trim_mean(values, 0.25)``; with 3 values it cuts none and is the mean).

    Example:
        >>> iqm([1, 2, 3, 4, 5, 6, 7, 100])   # the mean of 3, 4, 5, 6
        4.5
    """
    from scipy.stats import trim_mean

    vals = [float(v) for v in values]
    if not vals:
        raise ValueError("iqm: no values (every run failed or none ran); give at least one score.")
    return float(trim_mean(vals, 0.25))


def iqm_interval(
    scores_by_task: dict[Hashable, Sequence[float]], *, reps: int = 2000, confidence: float = 0.95, seed: int = 0,
) -> tuple[float, float, float]:
    """IQM over every (task, run) score and its stratified-bootstrap percentile interval: ``(iqm, low, high)``.

    As ``rliable`` computes it (Agarwal et al. 2021): each of ``reps`` resamples draws, *within every task*, as
    many runs as the task has, with replacement, and takes the IQM of the pooled scores; the interval is the
    resamples' ``(1 - confidence) / 2`` and ``(1 + confidence) / 2`` quantiles. Scores should be normalized (e.g. 0 =
    random, 1 = expert) so that tasks pool. With 3 runs per task the interval is wide: it says how little 3
    seeds pin down.

    Example:
        >>> point, low, high = iqm_interval({"a": [0.0, 0.0], "b": [1.0, 1.0]})
        >>> point, low, high   # a resample never mixes tasks, so every resample pools two 0s and two 1s
        (0.5, 0.5, 0.5)
    """
    import numpy as np
    from scipy.stats import trim_mean

    if not scores_by_task or any(len(v) == 0 for v in scores_by_task.values()):
        raise ValueError(f"iqm_interval: every task needs at least one score, got "
                         f"{ {k: len(v) for k, v in scores_by_task.items()} }.")
    if not (0.0 < confidence < 1.0) or int(reps) < 1:
        raise ValueError(f"iqm_interval: confidence must be in (0, 1) and reps >= 1, got {confidence!r}, {reps!r}.")
    rng = np.random.default_rng(seed)
    tasks = [np.asarray(v, dtype=np.float64) for v in scores_by_task.values()]
    point = float(trim_mean(np.concatenate(tasks), 0.25))
    stats = np.empty(int(reps))
    for i in range(int(reps)):
        stats[i] = trim_mean(np.concatenate([t[rng.integers(0, len(t), len(t))] for t in tasks]), 0.25)
    low, high = np.quantile(stats, [(1 - confidence) / 2, (1 + confidence) / 2])
    return point, float(low), float(high)


def markdown_table(header: Sequence[str], rows: Iterable[Sequence[Any]]) -> list[str]:
    """The lines of a markdown table: the header, the rule, one line per row (cells as ``str``).

    Example:
        >>> markdown_table(["method", "10"], [["reirl", "0.5"]])
        ['| method | 10 |', '|---|---|', '| reirl | 0.5 |']
    """
    return [markdown_row(header), "|---" * len(header) + "|"] + [markdown_row(row) for row in rows]


def markdown_row(cells: Sequence[Any]) -> str:
    """One line of a markdown table (:func:`markdown_table`)."""
    return "| " + " | ".join(str(c) for c in cells) + " |"


def write_table(path: Path, text: str, *, echo: bool = False) -> Path:
    """Write a reproduction's table ``text`` beside its ``results.json`` (atomically); print it with ``echo``."""
    path = Path(path)
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(text if text.endswith("\n") else text + "\n")
    tmp.replace(path)
    if echo:
        print(text)
    return path


@contextlib.contextmanager
def figure(path: Path, panels: int, *, panel_size: tuple[float, float], dpi: int, rows: int = 1,
           layout: dict[str, Any] | None = None) -> Iterator[tuple[Any, list]]:
    """``with figure(path, 3, panel_size=(5, 4), dpi=120) as (fig, axes): ...``: draw one panel per axis; on exit
    the figure is laid out (``layout``: ``tight_layout`` arguments), saved to ``path`` and closed.

    The Agg backend is selected, so a reproduction draws on a machine without a display.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cols = -(-panels // rows)
    fig, axes = plt.subplots(rows, cols, figsize=(panel_size[0] * cols, panel_size[1] * rows), squeeze=False)
    try:
        yield fig, [ax for row in axes for ax in row]
        fig.tight_layout(**(layout or {}))
        fig.savefig(Path(path), dpi=dpi)
    finally:
        plt.close(fig)


def run_grid(
    keys: Iterable[Hashable],
    run_one: Callable[[Any], dict | list[dict]],
    path: Path,
    *,
    key_of: Callable[[dict], Hashable],
    summarize: Callable[[list[dict]], Any],
    header: dict[str, Any] | None = None,
    resume_settings: dict[str, Any] | None = None,
    records: list[dict] | None = None,
    skip: Callable[[Any], Hashable] | None = None,
    on_record: Callable[[Any, dict], None] | None = None,
    write: Callable[[list[dict]], Any] | None = None,
) -> list[dict]:
    """Run every key of the grid not already finished; write ``path`` after each record.

    Args:
        keys: the grid, in run order.
        run_one: ``run_one(key) -> record``, or a list of records (a group that shares its data, e.g. every
            method fitted on the same N samples).
        path: the ``results.json``.
        key_of: a record's key (what ``skip(key)`` is compared with).
        summarize: the domain's table of the records, written with them.
        header: written with the records (the settings a record depends on).
        resume_settings: finished records are kept only from a file written with these header values
            (default: ``header``).
        records: the finished records to start from (default: :func:`finished_records` of ``path``).
        skip: the key a grid entry's record will carry (default: the entry itself).
        on_record: called with (key, record) after each run (progress lines).
        write: writes the records after each run instead of :func:`write_records` (then ``summarize`` and
            ``header`` are the domain's business).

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
        records.extend(rec if isinstance(rec, list) else [rec])
        if on_record is not None:
            on_record(key, rec)
        if write is None:
            write_records(path, records, summarize(records), **header)
        else:
            write(records)
    return records
