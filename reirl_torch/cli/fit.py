"""``reirl fit``: the command line (a recipe name, ``--name``, ``--trust``) turned into LightningCLI's
arguments, every class path checked before anything is imported, and the fit run, leaving no empty run
folder behind when it fails to start.

Example:
    >>> _fit_argv(["--trainer.max_epochs", "5", "--name", "mine"])
    (['--trainer.max_epochs', '5'], 'mine')
"""

from __future__ import annotations

import json
import re
import sys
import warnings
from pathlib import Path

from reirl_torch.cli.common import _remove_empty_parents, _quiet_lightning, resolve_recipe
from reirl_torch.cli.fit_cli import _ParsedOK, _fit_cli_class, _pop_init_args_overrides, _reserved
from reirl_torch.errors import UserError

__all__ = ["check_fit_args"]

VERDICT_COVERS = (r"RE-IRL fit: effective sample size", r"REIRLModule: the RE-IRL (dual|fit) ")
"""The fit warnings whose content the ``fit: ...`` verdict line carries (a low ESS, a fit that is not a
result): ``reirl fit`` does not print them a second time."""


def _fit_argv(argv: list[str]) -> tuple[list[str], str | None]:
    """``reirl fit NAME ...`` -> ``--config recipes/NAME.yaml ...``; pops ``--name RUN`` (the run folder name)."""
    argv = list(argv)
    name = None
    for i, a in enumerate(argv):
        if a == "--name" and i + 1 < len(argv):
            name = argv[i + 1]
            del argv[i : i + 2]
            break
        if a.startswith("--name="):
            name = a.split("=", 1)[1]
            del argv[i]
            break
    if argv and not argv[0].startswith("-"):  # `reirl fit racetrack ...`
        argv = ["--config", str(resolve_recipe(argv[0])), *argv[1:]]
    for i, a in enumerate(argv):
        if a == "--config" and i + 1 < len(argv):
            argv[i + 1] = str(resolve_recipe(argv[i + 1]))
    return argv, name


def _prepare_fit_argv(argv: list[str], check_files: bool = True) -> tuple[list[str], str | None, list[str]]:
    """``--trust`` popped, the recipe resolved, every class path checked (nothing imported), and the trusted
    modules passed on as ``--model.trusted_modules`` (the only way that argument is set): returns
    ``(argv, run name, trusted modules)``."""
    from reirl_torch import trust

    from reirl_torch.cli.precheck import precheck_fit_argv

    argv, extra = trust.pop_trust_args(argv)
    trusted = list(trust.trusted_modules(extra))
    argv, name = _fit_argv(argv)
    if "--help" not in argv:  # (--help-all: LightningCLI's own list, which parses nothing else)
        precheck_fit_argv(argv, check_files)  # names, value types and files, before any framework is imported
    trust.check_fit_class_paths(argv, trusted)
    return [*argv, "--model.trusted_modules", json.dumps(trusted)], name, trusted


def check_fit_args(argv: list[str]) -> None:
    """Parse and validate ``reirl fit`` arguments as ``reirl fit`` would, building and running nothing (the
    files it names need not exist yet).

    Raises:
        SystemExit: with LightningCLI's message when an argument is wrong.
    """
    from reirl_torch import trust

    argv, name, trusted = _prepare_fit_argv(argv, check_files=False)  # (the files may not be made yet)
    try:
        with trust.trusting(trusted), trust.parser_guard(trusted):
            _run_fit_cli(argv, run_name=name, check_only=True)
    except _ParsedOK:
        return


def _discard_failed_start(started: dict) -> None:
    """A fit that failed before its first checkpoint leaves no run folder behind (a resume keeps its own)."""
    import shutil

    folder = started.get("folder")
    if folder is None or started.get("resumed") or started.get("existed") or not Path(folder).is_dir():
        return
    if any(Path(folder).glob("*.ckpt")):
        return
    shutil.rmtree(folder, ignore_errors=True)
    _remove_empty_parents(Path(folder))


def _run_fit_cli(argv: list[str], run_name: str | None = None, check_only: bool = False):
    from reirl_torch.lightning import REIRLDataModule, REIRLModule

    cls = _fit_cli_class()
    argv, cls.init_args_overrides = _pop_init_args_overrides(argv)
    cls.run_name, cls.check_only, cls.started = run_name, check_only, {}
    # `args` below come from this command line, so LightningCLI's "args and sys.argv both given" warning is
    # noise here; sys.argv itself must stay as it is (Lightning's DDP launcher re-runs it for the workers)
    warnings.filterwarnings("ignore", message=r"LightningCLI's args parameter is intended to run from within Python")
    from argparse import ArgumentError

    try:
        return cls(
            REIRLModule,
            REIRLDataModule,
            args=["fit", *argv],
            seed_everything_default=0,
            save_config_kwargs={"overwrite": True},
            trainer_defaults={"accelerator": "cpu", "devices": 1, "deterministic": True, "log_every_n_steps": 1, "max_epochs": 20},
            parser_kwargs={"exit_on_error": False, "fit": {"exit_on_error": False}},
        )
    except ArgumentError as e:
        _discard_failed_start(cls.started)
        raise _fit_parse_error(e) from None
    except BaseException:
        _discard_failed_start(cls.started)
        raise


def _fit_parse_error(error: BaseException) -> BaseException:
    """LightningCLI's parse error as one line: a misspelt or unknown option keeps the parser's exit status 2
    (:class:`SystemExit`), a value of the wrong type or out of range is a :class:`UserError` (exit 1)."""
    text = " ".join(str(error).split())
    if re.search(r"unrecognized arguments|unrecognized option|ambiguous option", text, re.I):
        print(f"reirl fit: {text}. Check the spelling; `reirl fit --help-all` lists every option.", file=sys.stderr)
        return SystemExit(2)
    return UserError(f"{text}. Give a value of that type (`reirl fit --help-all` lists every option with its type).")


def _fit(argv: list[str]) -> int:
    from reirl_torch import trust

    if "-h" in argv or "--help" in argv:  # the short help; the full LightningCLI list is --help-all
        from reirl_torch.cli.precheck import fit_help

        print(fit_help())
        return 0
    argv = ["--help" if a == "--help-all" else a for a in argv]
    _quiet_lightning()
    for covered in VERDICT_COVERS:  # said once, in the fit's verdict line, instead of from Lightning's frames
        warnings.filterwarnings("ignore", message=covered, category=RuntimeWarning)
    argv, name, trusted = _prepare_fit_argv(argv)
    try:
        with trust.trusting(trusted), trust.parser_guard(trusted):
            _run_fit_cli(argv, run_name=name)
    except BaseException:
        for folder in _reserved:  # a failed start leaves no empty version folder behind
            try:
                folder.rmdir()  # only when empty
            except OSError:
                pass
        raise
    finally:
        _reserved.clear()
    return 0
