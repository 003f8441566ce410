"""What every ``reirl`` command shares: recipes, run folders and ``--out``, the trust list of a command line,
and keeping Lightning's banner lines quiet.

Example:
    >>> from reirl_torch.cli.common import _ckpt_run_name
    >>> _ckpt_run_name("runs/fit/pendulum/version_3/last.ckpt")
    'pendulum'
"""

from __future__ import annotations

from pathlib import Path

from reirl_torch.errors import UserError

__all__ = ["recipe_dirs", "known_recipes", "resolve_recipe", "check_checkpoint_arg", "format_metrics"]


def recipe_dirs() -> list[Path]:
    """Where recipe YAMLs are looked up: ``./recipes`` and the repository's ``recipes/``."""
    here = Path(__file__).resolve().parent.parent.parent / "recipes"
    dirs = [Path.cwd() / "recipes", here]
    return [d for i, d in enumerate(dirs) if d.is_dir() and d not in dirs[:i]]


def known_recipes() -> list[str]:
    return sorted({p.stem for d in recipe_dirs() for p in d.glob("*.yaml")})


def resolve_recipe(name: str) -> Path:
    """Path of recipe ``name`` (a YAML path or a recipe name).

    Raises:
        SystemExit: naming the unknown recipe and listing the known ones.
    """
    p = Path(name)
    if p.suffix in (".yaml", ".yml"):
        if not p.is_file():
            raise SystemExit(f"reirl: recipe file {name} does not exist; known recipes: {', '.join(known_recipes())}")
        return p
    for d in recipe_dirs():
        if (d / f"{name}.yaml").is_file():
            return d / f"{name}.yaml"
    raise SystemExit(f"reirl: unknown recipe {name!r}; known recipes: {', '.join(known_recipes()) or '(none found)'}")


def _trust_list(values: list[str] | None) -> list[str]:
    from reirl_torch.trust import split_trust_values

    return split_trust_values(values)



class _DropLitLoggerTip:
    def filter(self, record) -> bool:  # logging.Filter protocol
        return "litlogger" not in str(record.msg)


def _quiet_lightning() -> None:
    """Silence what Lightning prints that carries nothing for us (each filter is scoped to its source)."""
    import logging

    # "Tip: ... litlogger" is an advertisement that the logger connector logs through rank_zero's logger;
    # drop that one record (the GPU/TPU lines on the same logger stay)
    log = logging.getLogger("lightning.pytorch.utilities.rank_zero")
    if not any(isinstance(f, _DropLitLoggerTip) for f in log.filters):
        log.addFilter(_DropLitLoggerTip())
    # (the pytree FutureWarning of Lightning 2.6 is filtered where Lightning enters: reirl_torch.lightning)


class _lightning_silenced:
    """No Lightning INFO lines (the GPU/TPU banner, "Seed set to", logger tips) while a harness fits many
    rewards in a row; warnings and errors still show."""

    _NAMES = ("lightning.pytorch", "lightning.fabric")

    def __enter__(self):
        import logging

        import lightning.pytorch  # noqa: F401 - its import sets its loggers to INFO: import first, then quieten

        _quiet_lightning()
        self._levels = {n: logging.getLogger(n).level for n in self._NAMES}
        for n in self._NAMES:
            logging.getLogger(n).setLevel(logging.WARNING)
        return self

    def __exit__(self, *exc) -> None:
        import logging

        for n, level in self._levels.items():
            logging.getLogger(n).setLevel(level)


def _ckpt_run_name(ckpt: str) -> str:
    """The run folder name of a checkpoint: ``checkpoints/racetrack.ckpt`` -> racetrack,
    ``runs/fit/pendulum/last.ckpt`` and ``runs/fit/pendulum/version_3/last.ckpt`` -> pendulum."""
    p = Path(ckpt)
    if p.stem != "last" and not p.stem.startswith("epoch="):
        return p.stem or "checkpoint"
    q = p.parent
    if q.name.startswith("version_"):
        q = q.parent
    return q.name or p.stem


def _out_folder(command: str, ckpt: str, out: str | None) -> Path:
    from reirl_torch import runs

    return Path(out) if out else runs.run_dir(command, _ckpt_run_name(ckpt))


def _link_if_run(out: Path, given: str | None) -> None:
    if not given:
        from reirl_torch import runs

        runs.link_latest(out)


def _check_out_arg(out: str | None) -> None:
    """``--out DIR`` must name a folder (new or existing), checked before any work."""
    if out is None:
        return
    if not out.strip():
        raise UserError("--out is empty; give a folder path (e.g. --out my_results) or leave --out out.")
    p = Path(out)
    if p.exists() and not p.is_dir():
        raise UserError(f"--out {out} is an existing file, not a folder; give a folder path (new or existing).")
    for parent in p.parents:  # a file where a parent folder should be
        if parent.exists():
            if not parent.is_dir():
                raise UserError(f"--out {out}: {parent} is a file, not a folder; give a folder path.")
            break


def check_checkpoint_arg(ckpt: str, command: str) -> None:
    """``--ckpt``: a local file that exists, checked before any framework is imported (a URL or a
    ``package://`` name is left to the loader, which refuses or resolves it).

    Raises:
        MissingFileError: naming the path and where checkpoints come from.
    """
    from reirl_torch.errors import MissingFileError

    if "://" in ckpt or Path(ckpt).expanduser().is_file():
        return
    raise MissingFileError(f"checkpoint {ckpt} does not exist (or is not a file); give a .ckpt written by "
                           f"`reirl fit` (runs/fit/<name>/last.ckpt links the newest) or a shipped one "
                           f"(checkpoints/racetrack.ckpt): reirl {command} --ckpt runs/fit/<name>/last.ckpt")


def format_metrics(res: dict) -> str:
    """``key: value`` lines with the keys right-aligned to the longest and numbers to 4 significant digits."""
    width = max((len(str(k)) for k in res), default=0)

    def show(v) -> str:
        if isinstance(v, float):
            return f"{v:.4g}"
        if isinstance(v, dict):
            return ", ".join(f"{k}={show(x)}" for k, x in v.items())
        if isinstance(v, (list, tuple)) and all(isinstance(x, float) for x in v):
            return "[" + ", ".join(f"{x:.4g}" for x in v) + "]"
        return str(v)

    return "\n".join(f"{str(k):>{width}}: {show(v)}" for k, v in res.items())


def _remove_empty_parents(folder: Path) -> None:
    """``runs/<command>/<name>``, ``runs/<command>``, ``runs`` above a removed run folder: those left empty."""
    for parent in list(folder.parents)[:3]:
        try:
            parent.rmdir()
        except OSError:
            break
