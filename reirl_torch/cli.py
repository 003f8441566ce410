"""The ``reirl`` command line.

    reirl fit racetrack                         # LightningCLI: fit theta, checkpoints, CSV/TensorBoard logs
    reirl fit --config recipes/racetrack.yaml   # the same, by file
    reirl fit racetrack --ckpt_path runs/fit/racetrack/last.ckpt   # resume (continue) the newest fit
    reirl fit racetrack --ckpt_path runs/fit/racetrack/last.ckpt --trainer.max_epochs 40   # train further
    reirl evaluate --ckpt runs/fit/racetrack/last.ckpt   # the paper's metrics of a fitted reward
    reirl recover --ckpt checkpoints/racetrack.ckpt      # PPO on the fitted reward: policy.pt, config.json, recover.json
    reirl recover --ckpt checkpoints/racetrack.ckpt --out my_policy      # the same, into my_policy/
    reirl reproduce racetrack|racetrack_long|gridworld|ball_in_cup|control|locomotion [--seeds S] [--samples 10,20,...] [--out DIR]
        (tabular: [--methods ...] [--features classes|onehot|spatial] [--reirl-optimizer lbfgs|subgradient]
         [--reirl-steps K] [--reirl-step-size A] [--reirl-l2 L] [--hoeffding-delta D])

Every command writes under runs/<command>/<name>/version_<k>/ (a new k per run; runs/<command>/<name>/last
links the newest; with --trainer.default_root_dir D, D/fit/<name>/version_<k>/; evaluate, recover and
reproduce take --out DIR instead) and prints where it wrote. <name> is the recipe (fit), the checkpoint's
run or file name (evaluate, recover: runs/fit/pendulum/last.ckpt -> pendulum) or the benchmark (reproduce).
A run that fails before writing anything leaves no folder behind.
User errors are one line on stderr, `reirl <command>: <message>` (REIRL_TRACEBACK=1 shows the traceback).
"""

from __future__ import annotations

import argparse
import json
import os
import re
import signal
import sys
import warnings
from pathlib import Path

from reirl_torch.errors import UserError

__all__ = ["main", "recipe_dirs", "resolve_recipe", "build_parser", "check_fit_args"]

REPRODUCIBLE = ("racetrack", "racetrack_long", "gridworld", "ball_in_cup", "control", "locomotion")
CKPT_HELP = (
    "a REIRLModule checkpoint: a local .ckpt file written by `reirl fit` (e.g. runs/fit/racetrack/last.ckpt, "
    "the newest fit) or a shipped one (checkpoints/racetrack.ckpt); loaded with weights_only=True"
)


def recipe_dirs() -> list[Path]:
    """Where recipe YAMLs are looked up: ``./recipes`` and the repository's ``recipes/``."""
    here = Path(__file__).resolve().parent.parent / "recipes"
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


def _arg(type_check):
    """argparse ``type=`` from a :mod:`reirl_torch.validation` check (its message becomes argparse's error)."""

    def parse(text: str):
        try:
            return type_check(text)
        except (TypeError, ValueError) as e:
            raise argparse.ArgumentTypeError(str(e)) from None

    parse.__name__ = getattr(type_check, "__name__", "value")
    return parse


def _int_at_least(minimum: int, name: str, maximum: int | None = None):
    from reirl_torch.validation import check_int, check_trajectory_budget

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise ValueError(f"{name} must be an integer, got {text!r}.") from None
        value = check_int(value, name, minimum=minimum, maximum=maximum)
        check_trajectory_budget(value, None, f"{name} {value}")  # a count this machine could never hold
        return value

    return _arg(parse)


def _positive_real_arg(name: str):
    from reirl_torch.validation import check_real

    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise ValueError(f"{name} must be a number, got {text!r}.") from None
        return check_real(value, name, low=0.0, low_open=True)

    return _arg(parse)


def _choice_arg(name: str, choices: tuple[str, ...]):
    def parse(text: str) -> str:
        if text not in choices:
            raise ValueError(f"{name} must be one of {', '.join(choices)}, got {text!r}.")
        return text

    return _arg(parse)


class _Parser(argparse.ArgumentParser):
    """argparse, except that a bad *value* of a known option is one line ``reirl <cmd>: ...`` with exit status
    1 (the usage text and status 2 stay for misspelt or missing options)."""

    def error(self, message: str):  # type: ignore[override]
        if message.startswith("argument ") and ": " in message and "expected one argument" not in message:
            raise SystemExit(f"{self.prog}: {message.split(': ', 1)[1]}")
        super().error(message)


def _seed_arg(text: str) -> int:
    """``--seed``: an integer in [0, 2**32 - 1] (:func:`reirl_torch.seeding.check_seed`)."""
    from reirl_torch.seeding import check_seed

    try:
        return check_seed(text, "--seed")
    except ValueError as e:
        raise argparse.ArgumentTypeError(str(e)) from None


def check_resume_checkpoint(path: str | None, trusted_modules: list[str] | None = None) -> dict | None:
    """``reirl fit --ckpt_path``: refuse URLs and corrupt/truncated files and check the stored hparams,
    before Lightning touches the file (it is then read by ``AtomicCheckpointIO``, ``weights_only=True``).
    The class paths the file needs are checked against ``trusted_modules`` (the config's), never against a
    list saved in the file; nothing is imported.

    Returns:
        the checkpoint's hyperparameters without ``trusted_modules`` (None for no path / a Lightning alias).

    Raises:
        ValueError: naming the file and what is wrong.
    """
    from reirl_torch.checkpoints import is_lightning_alias, read_checkpoint
    from reirl_torch.validation import check_hparams

    if path is None or path.lower() in ("null", "none", "") or is_lightning_alias(path):
        return None
    ckpt = read_checkpoint(path, name="--ckpt_path")
    hp = ckpt.get("hyper_parameters")
    if hp is None or not isinstance(ckpt.get("state_dict"), dict):
        raise ValueError(f"--ckpt_path {path} is not a Lightning checkpoint of a fit (no 'state_dict'/'hyper_parameters').")
    from reirl_torch.lightning import REIRLModule

    from reirl_torch.features.factory import check_trusted, feature_class_paths
    from reirl_torch.lightning import CLASS_PATHS_KEY

    if isinstance(hp, dict):  # class paths against the config's trusted modules, never the file's own list
        hp = {k: v for k, v in hp.items() if not str(k).startswith("_") and k != "trusted_modules"}
        recorded = ckpt.get(CLASS_PATHS_KEY) or []
        check_trusted([*(recorded if isinstance(recorded, list) else [recorded]), *feature_class_paths(hp.get("features"))],
                      trusted_modules, where=f"--ckpt_path {path}")
    check_hparams({**hp, "trusted_modules": trusted_modules} if isinstance(hp, dict) else hp, REIRLModule.__init__,
                  where=f"--ckpt_path {path}: ")
    return hp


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


def format_normalized_summary(records: list[dict], name: str, level: float = 0.9) -> str:
    """The closing table of ``reirl reproduce control|locomotion``: per task and method, the final normalized
    true return (the share of the way from random, 0, to the expert, 1; the README's headline), mean +- std
    over seeds, and how many seeds reached ``level`` with the median env steps it took.

    Example:
        >>> rec = {"task": "cartpole", "method": "reirl", "final": 1.0, "env_steps": 10, "curve": [{"env_steps": 10, "normalized": 1.0}]}
        >>> print(format_normalized_summary([rec], "control").splitlines()[-1])
        cartpole   reirl                  1  1.000 +- 0.000         1 / 1                     10
    """
    from reirl_torch.reproduce.control import summarize

    rows = summarize(records, level)
    w = max([18, *(len(r["method"]) for r in rows)])
    head = f"{'task':10s} {'method':{w}s} {'seeds':>5s}  {'final normalized':16s} {f'seeds >= {level}':>11s} {f'median steps to {level}':>22s}"
    lines = [f"{name} summary: final normalized true return (0 = random, 1 = expert), mean +- std over seeds", head,
             "-" * len(head)]
    for r in rows:
        steps = r.get(f"median_steps_to_{level}")
        final = f"{r['final_mean']:.3f} +- {r['final_std']:.3f}"
        reached = f"{r[f'seeds_reaching_{level}']} / {r['seeds']}"
        lines.append(f"{r['task']:10s} {r['method']:{w}s} {r['seeds']:5d}  {final:16s} {reached:>11s} "
                     f"{'-' if steps is None else f'{steps:.0f}':>22s}")
    return "\n".join(lines)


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


def _completed_epochs(ckpt: dict) -> int:
    """Epochs whose training ended in ``ckpt`` (it is written in the epoch-end hooks, before Lightning counts
    the epoch as ``completed``; ``processed`` counts it already)."""
    try:
        progress = ckpt["loops"]["fit_loop"]["epoch_progress"]["current"]
        return int(max(progress["completed"], progress.get("processed", 0)))
    except (KeyError, TypeError, ValueError):
        return int(ckpt.get("epoch", -1)) + 1


_RUN_FOLDER_VAR = "REIRL_RUN_FOLDER"
_reserved: list[Path] = []  # run folders this process reserved (removed again if a failed start left them empty)


def _fit_cli_class():
    from lightning.pytorch.callbacks import ModelCheckpoint
    from lightning.pytorch.cli import LightningCLI

    from reirl_torch import runs

    class RunCheckpoint(ModelCheckpoint):
        """``version_<k>/last.ckpt`` after every epoch, and ``runs/fit/<name>/last.ckpt`` linked to it."""

        def on_train_epoch_end(self, trainer, pl_module) -> None:
            # with save_top_k=0 Lightning writes last.ckpt only "when a top-k file was saved", i.e. never
            # before the end; ours is written (atomically) at the end of every completed epoch, after the
            # module's own epoch-end hook (adaptive rounds), so that a resume sees exactly that state
            if not self._should_skip_saving_checkpoint(trainer):
                self._save_last_checkpoint(trainer, self._monitor_candidates(trainer))

        def _save_checkpoint(self, trainer, filepath: str) -> None:
            super()._save_checkpoint(trainer, filepath)
            if trainer.is_global_zero and Path(filepath).name == "last.ckpt":
                runs.link_latest(Path(filepath).parent, "last.ckpt")

    class ReirlCLI(LightningCLI):
        run_name: str | None = None
        run_folder: Path | None = None
        resumed: bool = False
        nothing_to_do: str | None = None
        check_only: bool = False

        init_args_overrides: list[tuple[str, list[str], str]] = []
        started: dict = {}  # {"folder": version folder, "resumed": bool}, for _run_fit_cli's clean-up

        def parse_arguments(self, parser, args) -> None:
            super().parse_arguments(parser, args)
            _apply_init_args_overrides(self.config, self.init_args_overrides)

        def add_arguments_to_parser(self, parser):  # one env setting drives data and model
            parser.link_arguments("data.env", "model.env")
            parser.link_arguments("data.env_kwargs", "model.env_kwargs")

        def _parse_ckpt_path(self) -> None:
            """Lightning's own version merges the file's hyperparameters into the model config (which would let
            a file set ``trusted_modules``); ours checks the file first and never takes its trust list."""
            sub = self.config.get("subcommand")
            seed = self.config[sub].get("seed_everything") if sub else None
            if seed is not None and not isinstance(seed, bool):  # (before Lightning's seed_everything uses it)
                from reirl_torch.seeding import check_seed

                check_seed(seed, "--seed_everything")
            path = self.config[sub].get("ckpt_path") if sub else None
            if not path or self.check_only:  # check_fit_args parses the command line only
                return
            hp = check_resume_checkpoint(str(path), self.config[sub].model.get("trusted_modules"))
            if hp:
                _check_same_env(str(path), hp, self.config[sub].data)
                self.config = self.parser.parse_object({sub: {"model": hp}}, self.config)

        def before_instantiate_classes(self) -> None:
            if self.check_only:  # arguments parsed and validated: stop before building anything
                raise _ParsedOK
            cfg = self.config[self.subcommand]
            _check_trainer_settings(cfg.trainer)  # before a folder is reserved or anything is built
            name = self.run_name
            if name is None:
                cfgs = cfg.get("config") or []
                name = Path(str(cfgs[-1])).stem if cfgs else str(cfg.data.env)
            ckpt_path = cfg.get("ckpt_path")
            root = cfg.trainer.get("default_root_dir") or runs.RUNS_ROOT  # a given default_root_dir is the runs root
            version = None
            if ckpt_path:  # (checked in _parse_ckpt_path, before anything of the file was used)
                inside = runs.version_of(ckpt_path)
                if inside is not None and inside[0].parent == (Path(root) / "fit" / name).resolve():
                    version, self.resumed = inside[1], True  # continue the run in its own folder
                self._check_resumable(str(ckpt_path), int(cfg.trainer.max_epochs or 0))
            child = os.environ.get("LOCAL_RANK", "0") != "0" or os.environ.get("NODE_RANK", "0") != "0"
            if child and os.environ.get(_RUN_FOLDER_VAR):  # a DDP worker that Lightning launched: rank 0's folder
                self.run_folder = Path(os.environ[_RUN_FOLDER_VAR])
                existed = True
            else:  # a new run reserves its folder atomically (concurrent fits of one name get distinct ones)
                existed = version is not None and runs.run_dir("fit", name, root=root, version=version).exists()
                self.run_folder = runs.run_dir("fit", name, root=root, version=version, create=True)
                if version is None:
                    _reserved.append(self.run_folder)
                os.environ[_RUN_FOLDER_VAR] = str(self.run_folder)  # inherited by the workers Lightning launches
            cfg.trainer.default_root_dir = str(self.run_folder)
            self.started.update(folder=self.run_folder, resumed=self.resumed, existed=existed)

        def _check_resumable(self, ckpt_path: str, max_epochs: int) -> None:
            from reirl_torch.checkpoints import is_lightning_alias, read_checkpoint

            if is_lightning_alias(ckpt_path):  # "last", "best", ...: Lightning resolves them
                return
            ckpt = read_checkpoint(ckpt_path, name="--ckpt_path")
            done = _completed_epochs(ckpt) if isinstance(ckpt, dict) else 0
            if max_epochs and done >= max_epochs:
                self.nothing_to_do = (
                    f"reirl fit: {ckpt_path} has already completed {done} epochs (max_epochs={max_epochs}); nothing to "
                    f"train. To train further, raise the limit: --trainer.max_epochs {done + max(done, 1)}"
                )

        def instantiate_trainer(self, **kwargs):
            from lightning.pytorch.loggers import CSVLogger, TensorBoardLogger

            trainer_cfg = self._get(self.config_init, "trainer", default={})
            folder = self.run_folder
            if trainer_cfg.get("logger") in (None, True):  # ours, in the run folder; a configured logger is kept
                k = int(folder.name.removeprefix("version_"))
                if self.resumed:
                    _set_metrics_aside(folder)  # CSVLogger deletes an existing metrics.csv; merged back after the fit
                kwargs["logger"] = [
                    CSVLogger(save_dir=str(folder.parent.parent), name=folder.parent.name, version=k),
                    TensorBoardLogger(save_dir=str(folder.parent.parent), name=folder.parent.name, version=k),
                ]
            extra = [self._get(self.config_init, c) for c in self._parser(self.subcommand).callback_keys]
            extra.append(RunCheckpoint(dirpath=str(folder), save_top_k=0, save_last=True, enable_version_counter=False))
            from lightning.fabric.utilities.exceptions import MisconfigurationException

            try:
                return self._instantiate_trainer({**trainer_cfg, **kwargs}, extra)
            except MisconfigurationException as e:  # Lightning's own "the user configured this wrongly"
                raise UserError(f"trainer settings: {' '.join(str(e).split())} Fix the --trainer.* option it names.") from None

        def fit(self, model, **kwargs):
            if self.nothing_to_do:
                print(self.nothing_to_do)
                if not self.resumed:  # the folder reserved for this run stays unused
                    for p in sorted(self.run_folder.rglob("*"), reverse=True):
                        p.unlink() if p.is_file() else p.rmdir()
                    self.run_folder.rmdir()
                return
            if self.resumed:  # the earlier metrics.csv was set aside and is merged back below
                warnings.filterwarnings("ignore", message=r"Experiment logs directory .* exists and is not empty")
            from lightning.pytorch.utilities.exceptions import SIGTERMException

            try:
                self.trainer.fit(model, **kwargs)
            except SIGTERMException:  # Lightning stops at the next batch boundary and exits with status 0
                raise _Interrupted(self.run_folder, "SIGTERM", 128 + signal.SIGTERM) from None
            except SystemExit as e:  # Lightning's Ctrl-C handling ends in sys.exit(1)
                if self.trainer.interrupted:
                    raise _Interrupted(self.run_folder, "SIGINT (Ctrl-C)", 128 + signal.SIGINT) from None
                raise e
            if self.trainer.is_global_zero:  # under DDP every rank runs this; one merges and reports
                _merge_metrics(self.run_folder)
                _report_fit(self.run_folder, model)

    return ReirlCLI


def _check_trainer_settings(trainer) -> None:
    """``--trainer.*`` values that Lightning would take for something else or fail on late.

    Raises:
        UserError: naming the option and a valid value.
    """
    import torch

    get = trainer.get if hasattr(trainer, "get") else lambda k, d=None: getattr(trainer, k, d)
    for name, minimum, meaning in (("max_epochs", 0, "0 trains nothing; Lightning's -1 (no limit) does not end a fit"),
                                   ("min_epochs", 0, ""), ("max_steps", -1, "-1 means no limit"),
                                   ("log_every_n_steps", 1, "")):
        value = get(name, None)
        if value is None:
            continue
        if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
            raise UserError(f"--trainer.{name} {value!r} is invalid: it must be an integer >= {minimum}"
                            + (f" ({meaning})" if meaning else "") + f"; e.g. --trainer.{name} {max(minimum, 20) if name == 'max_epochs' else max(minimum, 1)}.")
    accelerator = get("accelerator", None)
    if isinstance(accelerator, str):
        wanted = accelerator.lower()
        if wanted in ("gpu", "cuda") and not torch.cuda.is_available():
            raise UserError(f"--trainer.accelerator {accelerator}: this machine has no CUDA GPU (torch "
                            f"{torch.__version__}, torch.cuda.is_available() is False); use --trainer.accelerator cpu "
                            "(the default) or install a CUDA build of torch on a GPU machine.")
        if wanted == "mps" and not torch.backends.mps.is_available():
            raise UserError(f"--trainer.accelerator {accelerator}: Apple MPS is not available here; use --trainer.accelerator cpu.")


def _check_same_env(path: str, hp: dict, data) -> None:
    """``--ckpt_path`` must be a fit of the env this config fits (the file's env would otherwise be mixed
    with this config's data).

    Raises:
        UserError: naming both envs and the fix.
    """
    get = data.get if hasattr(data, "get") else lambda k, d=None: getattr(data, k, d)
    mine, theirs = (get("env", None), dict(get("env_kwargs", None) or {})), (hp.get("env"), dict(hp.get("env_kwargs") or {}))
    if mine != theirs:
        raise UserError(
            f"--ckpt_path {path} is a fit of env {theirs[0]!r} (env_kwargs {theirs[1]}), but this config fits "
            f"{mine[0]!r} (env_kwargs {mine[1]}); resume with the recipe the checkpoint was fitted with, or give a "
            "checkpoint of this recipe.")


class _Interrupted(Exception):
    """A fit stopped by a signal: the last completed epoch's ``last.ckpt`` is on disk; exit non-zero."""

    def __init__(self, folder: Path, signame: str, status: int) -> None:
        ckpt = folder / "last.ckpt"
        if ckpt.is_file():
            from reirl_torch.checkpoints import read_checkpoint

            done = _completed_epochs(read_checkpoint(ckpt))
            what = (f"{ckpt} holds the last completed epoch ({done}); resume with "
                    f"reirl fit <the same recipe and options> --ckpt_path {ckpt}")
        else:
            what = f"no epoch had completed, so there is no checkpoint in {folder}; start the fit again"
        super().__init__(f"interrupted by {signame}: {what}")
        self.status = status


def _set_metrics_aside(folder: Path) -> None:
    if (folder / "metrics.csv").is_file():
        j = len(list(folder.glob("metrics.part*.csv")))
        os.replace(folder / "metrics.csv", folder / f"metrics.part{j}.csv")


def _merge_metrics(folder: Path) -> None:
    """``metrics.part*.csv`` (earlier sessions of a resumed fit) + ``metrics.csv`` -> one ``metrics.csv``."""
    import csv

    parts = sorted(folder.glob("metrics.part*.csv"), key=lambda p: int(p.stem.removeprefix("metrics.part")))
    if not parts:
        return
    rows: list[dict] = []
    fields: list[str] = []
    for p in [*parts, folder / "metrics.csv"]:
        if p.is_file():
            with open(p, newline="") as f:
                r = csv.DictReader(f)
                fields += [k for k in r.fieldnames or [] if k not in fields]
                rows += list(r)
    tmp = folder / ".metrics.csv.tmp"
    with open(tmp, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=fields)
        w.writeheader()
        w.writerows(rows)
    os.replace(tmp, folder / "metrics.csv")
    for p in parts:
        p.unlink()


def _report_fit(folder: Path, model) -> None:
    theta = model.theta.detach().cpu()
    names = list(getattr(model.feature_map, "feature_names", None) or [])
    shown = ", ".join(f"{n}={float(t):.4g}" if i < len(names) else f"{float(t):.4g}" for i, (n, t) in enumerate(zip(names + [""] * len(theta), theta[:12])))
    more = f", ... ({len(theta)} in all)" if len(theta) > 12 else ""
    link = folder.parent / "last.ckpt"
    print(f"theta = [{shown}{more}]")
    _print_trust(model)
    written = [f for f in ("last.ckpt", "metrics.csv", "config.yaml") if (folder / f).is_file()]
    if any(folder.glob("events.out.tfevents.*")):
        written.append("TensorBoard events")
    if not (folder / "last.ckpt").is_file():  # e.g. --trainer.max_epochs 0: nothing was trained
        print(f"wrote {folder}/ ({', '.join(written) or 'nothing'}); no epoch was trained, so no checkpoint was written")
        return
    print(f"wrote {folder}/ ({', '.join(written)}); {link} -> {folder.name}/last.ckpt")
    from reirl_torch.evaluation import CHECKPOINT_EVALUATORS

    if getattr(model, "model", None) is not None or model.hparams.env in CHECKPOINT_EVALUATORS:
        print(f"next: reirl evaluate --ckpt {link}")  # an exact (tabular) model to plan with, or the env's own test
    else:  # no model to plan with: recover a policy with PPO, scored by the true return
        print(f"next: reirl recover --ckpt {link}")


def _print_trust(model) -> None:
    """The fit's trust diagnostics (reirl_torch.objectives.diagnostics) and the auto-regularization choice."""
    d = getattr(model, "fit_diagnostics", None)
    if d is not None:
        print(f"fit: {d.status} (bounded={d.bounded}, attained={d.attained}, optimality_residual={d.optimality_residual:.3g} "
              f"<= {d.tolerance:g}: converged={d.converged}, tilted_ess={d.tilted_ess:.1f} of {d.num_samples}, "
              f"max_weight={d.max_weight:.3g})")
        if d.problem():
            print(f"warning: not a result: {d.problem()}")
    sel = getattr(model, "selection", None)
    if sel:
        c = sel["choice"]
        print(f"regularization=auto: l2={c['l2']:g}, epsilon_scale={c['epsilon_scale']:g} "
              f"(held-out score {c['mean']:.4g} +- {c['se']:.2g}; {sel['folds']}-fold, {len(sel['grid'])} settings)")


class _ParsedOK(Exception):
    pass


def _prepare_fit_argv(argv: list[str]) -> tuple[list[str], str | None, list[str]]:
    """``--trust`` popped, the recipe resolved, every class path checked (nothing imported), and the trusted
    modules passed on as ``--model.trusted_modules`` (the only way that argument is set): returns
    ``(argv, run name, trusted modules)``."""
    from reirl_torch import trust

    argv, extra = trust.pop_trust_args(argv)
    trusted = list(trust.trusted_modules(extra))
    argv, name = _fit_argv(argv)
    trust.check_fit_class_paths(argv, trusted)
    return [*argv, "--model.trusted_modules", json.dumps(trusted)], name, trusted


def check_fit_args(argv: list[str]) -> None:
    """Parse and validate ``reirl fit`` arguments as ``reirl fit`` would, building and running nothing.

    Raises:
        SystemExit: with LightningCLI's message when an argument is wrong.
    """
    from reirl_torch import trust

    argv, name, trusted = _prepare_fit_argv(argv)
    try:
        with trust.trusting(trusted), trust.parser_guard(trusted):
            _run_fit_cli(argv, run_name=name, check_only=True)
    except _ParsedOK:
        return


_INIT_ARGS = re.compile(r"^--(model\.features|data\.sampling_policy|data\.baseline)\.init_args\.([\w.]+)(?:=(.*))?$", re.S)


def _pop_init_args_overrides(argv: list[str]) -> tuple[list[str], list[tuple[str, list[str], str]]]:
    """``--model.features.init_args.degree 1`` -> ``("model.features", ["degree"], "1")``, removed from argv.

    ``features``, ``sampling_policy`` and ``baseline`` are plain ``{class_path, init_args}`` dicts (they are
    checked against the trusted modules before anything is imported), so jsonargparse does not expand their
    ``init_args``; these overrides are applied to the parsed dict instead, as LightningCLI does for a class.
    """
    out, overrides, i = [], [], 0
    while i < len(argv):
        m = _INIT_ARGS.match(argv[i])
        if m is None:
            out.append(argv[i])
            i += 1
            continue
        value = m.group(3)
        if value is None:
            if i + 1 >= len(argv):
                raise ValueError(f"{argv[i]} needs a value, e.g. {argv[i]} 1")
            value, i = argv[i + 1], i + 1
        overrides.append((m.group(1), m.group(2).split("."), value))
        i += 1
    return out, overrides


def _apply_init_args_overrides(config, overrides: list[tuple[str, list[str], str]]) -> None:
    """Set each ``init_args`` entry in the parsed config (values read as YAML, as on the command line).

    Raises:
        ValueError: when the setting is not a ``{class_path, init_args}`` spec (naming it and the fix).
    """
    import copy

    import yaml

    for key, path, text in overrides:
        full = f"fit.{key}" if "fit" in config else key
        spec = config.get(full)
        flag = f"--{key}.init_args.{'.'.join(path)}"
        if not isinstance(spec, dict) or "class_path" not in spec:
            raise ValueError(
                f"{flag}: {key} is {spec!r}, not a {{class_path, init_args}} spec; give the whole spec, e.g. "
                f"--{key} '{{class_path: reirl_torch.features.PolynomialFeatures, init_args: {{...}}}}'")
        spec = copy.deepcopy(spec)
        node = spec.setdefault("init_args", {})
        for j, part in enumerate(path[:-1]):
            nxt = node.get(part)
            if isinstance(nxt, dict) and "class_path" in nxt and path[j + 1] != "init_args":
                nxt = nxt.setdefault("init_args", {})  # a nested spec: --model.features.init_args.base.x
            elif not isinstance(nxt, dict):
                nxt = node[part] = {}
            node = nxt
        node[path[-1]] = yaml.safe_load(text)
        config[full] = spec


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


def _remove_empty_parents(folder: Path) -> None:
    """``runs/<command>/<name>``, ``runs/<command>``, ``runs`` above a removed run folder: those left empty."""
    for parent in list(folder.parents)[:3]:
        try:
            parent.rmdir()
        except OSError:
            break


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
        print(f"reirl fit: {text}. Check the spelling; `reirl fit --help` lists every option.", file=sys.stderr)
        return SystemExit(2)
    return UserError(f"{text}. Give a value of that type (`reirl fit --help` lists every option with its type).")


def _fit(argv: list[str]) -> int:
    from reirl_torch import trust

    _quiet_lightning()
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


def _trust_list(values: list[str] | None) -> list[str]:
    from reirl_torch.trust import split_trust_values

    return split_trust_values(values)


TRUST_HELP = ("also trust classes from MODULE (repeatable or comma-separated; reirl_torch is always trusted; "
              "REIRL_TRUSTED_MODULES=a,b does the same for every command)")


def build_parser(command: str) -> argparse.ArgumentParser:
    """The argparse parser of ``reirl evaluate | recover | reproduce`` (``fit`` is LightningCLI's)."""
    if command == "evaluate":
        p = _Parser(prog="reirl evaluate", allow_abbrev=False, description="The paper's metrics of a fitted reward checkpoint.")
        p.add_argument("--ckpt", required=True, help=CKPT_HELP)
        p.add_argument("--trials", type=_int_at_least(1, "--trials"), default=None, help="evaluation trials (default: the paper's 1000)")
        p.add_argument("--horizon", type=_int_at_least(1, "--horizon"), default=None,
                       help="steps per trial (default: the paper's, 50 racetrack / 100 gridworld; required for other envs)")
        p.add_argument("--seed", type=_seed_arg, default=0)
        p.add_argument("--regime", action="append", metavar="NAME", default=None,
                       help="ball_in_cup: the test regime(s) of the reproduction (slight, hard; repeatable; default: both)")
        p.add_argument("--trust", action="append", metavar="MODULE", help=TRUST_HELP)
        p.add_argument("--out", default=None,
                       help="folder for evaluate.json (default: runs/evaluate/<name>/version_<k>, a new k per run)")
        p.add_argument("--json", action="store_true", help="print JSON only")
        return p
    if command == "recover":
        p = _Parser(
            prog="reirl recover", allow_abbrev=False,
            description="Train a PPO policy on a fitted reward; report its true return next to the expert's and random's.",
        )
        p.add_argument("--ckpt", required=True, help=CKPT_HELP)
        p.add_argument("--trust", action="append", metavar="MODULE", help=TRUST_HELP)
        p.add_argument("--out", default=None,
                       help="folder for policy.pt (weights-only, with its config), config.json and recover.json (the "
                            "summary) (default: runs/recover/<name>/version_<k>, a new k per run)")
        p.add_argument("--frames", type=_int_at_least(1, "--frames"), default=None, help="PPO budget in env steps (default: the env's preset)")
        p.add_argument("--episodes", type=_int_at_least(1, "--episodes"), default=None, help="evaluation episodes (default: 10; 100 where the env has an exact model)")
        p.add_argument("--seed", type=_seed_arg, default=0)
        p.add_argument("--device", default=None, help="where PPO's networks and updates run: cpu or cuda (default: cpu)")
        p.add_argument("--init-policy", default=None, metavar="last_round|POLICY",
                       help="start PPO from the fit's last PPO round (last_round) or a saved policy file (e.g. "
                            "package://reirl_torch/data/hopper_bc.pt) instead of a fresh actor (default: fresh)")
        p.add_argument("--quiet", action="store_true", help="no progress bar")
        p.add_argument("--json", action="store_true", help="print the summary as JSON")
        return p
    if command == "reproduce":
        p = _Parser(prog="reirl reproduce", allow_abbrev=False, description="Regenerate the paper's figures.")
        p.add_argument("benchmark", help=f"one of {', '.join(REPRODUCIBLE)}")
        from reirl_torch.validation import check_samples_list

        p.add_argument("--seeds", type=_int_at_least(1, "--seeds"), default=None, help="number of seeds (default: 5 tabular, 5 ball_in_cup)")
        p.add_argument("--samples", type=_arg(check_samples_list), default=None, help="comma-separated numbers of sampled trajectories, e.g. 10,20,50")
        p.add_argument("--demos", type=_int_at_least(1, "--demos"), default=10, help="expert demonstrations (tabular)")
        p.add_argument("--seed", type=_seed_arg, default=0, help="base seed; run i uses BASE + i")
        p.add_argument("--out", type=str, default=None,
                       help="output folder (default: runs/reproduce/<benchmark>/version_<k>, a new k per run)")
        p.add_argument("--quick", action="store_true", help="tiny smoke run")
        p.add_argument("--methods", type=str, default=None, help="tabular, control, locomotion: comma-separated subset of the methods")
        p.add_argument("--from-scratch", action="store_true",
                       help="locomotion: PPO rows start from a fresh actor instead of the BC actor (rows <method>_scratch)")
        p.add_argument("--features", type=_choice_arg("--features", ("classes", "onehot", "spatial")), default="classes", help="gridworld learner features: classes|onehot|spatial")
        p.add_argument("--reirl-optimizer", type=_choice_arg("--reirl-optimizer", ("lbfgs", "subgradient")), default=None, help="tabular RE-IRL: lbfgs|subgradient")
        p.add_argument("--reirl-steps", type=_int_at_least(1, "--reirl-steps", maximum=10**7), default=None, help="tabular RE-IRL subgradient: number of Eq. 8 steps")
        p.add_argument("--reirl-step-size", type=_positive_real_arg("--reirl-step-size"), default=None, help="tabular RE-IRL subgradient: fixed step size")
        p.add_argument("--reirl-l2", type=float, default=None, help="tabular RE-IRL: l2 prior weight")
        p.add_argument("--hoeffding-delta", type=float, default=None, help="tabular RE-IRL: epsilon from Hoeffding with this delta")
        return p
    raise ValueError(f"no argparse parser for command {command!r}; commands: {', '.join(COMMANDS)}")


def _evaluate(argv: list[str]) -> int:
    a = build_parser("evaluate").parse_args(argv)
    _check_out_arg(a.out)
    if a.trials is not None and a.horizon is not None:
        from reirl_torch.validation import check_trajectory_budget

        check_trajectory_budget(a.trials, a.horizon, "--trials x --horizon")
    from reirl_torch.evaluation import evaluate_checkpoint

    options = {} if a.regime is None else {"regimes": [r for v in a.regime for r in v.split(",") if r]}
    res = evaluate_checkpoint(a.ckpt, num_trials=a.trials, horizon=a.horizon, seed=a.seed, trusted_modules=_trust_list(a.trust),
                              **options)
    out = _out_folder("evaluate", a.ckpt, a.out)
    out.mkdir(parents=True, exist_ok=True)
    record = {"checkpoint": str(a.ckpt), "trials": a.trials, "horizon": a.horizon, "seed": a.seed, **res}
    tmp = out / ".evaluate.json.tmp"
    tmp.write_text(json.dumps(record, indent=1))
    os.replace(tmp, out / "evaluate.json")
    _link_if_run(out, a.out)
    if a.json:  # stdout stays one JSON document; where it was saved goes to stderr
        print(json.dumps(res))
        print(f"wrote {out / 'evaluate.json'}", file=sys.stderr)
    else:
        for k, v in res.items():
            print(f"{k:>20}: {v}")
        print(f"wrote {out / 'evaluate.json'}")
    return 0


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


def _recover(argv: list[str]) -> int:
    a = build_parser("recover").parse_args(argv)
    _check_out_arg(a.out)
    from reirl_torch.ppo import recover_from_checkpoint

    kwargs: dict = {"seed": a.seed, "progress": not a.quiet}
    if a.frames is not None:
        kwargs["total_frames"] = a.frames
    if a.device is not None:
        from reirl_torch.ppo.loop import resolve_device

        try:
            kwargs["device"] = resolve_device(a.device)
        except ValueError as e:
            raise SystemExit(f"reirl recover: --device: {e}") from None
    from reirl_torch.trust import trusting

    if a.init_policy is not None:
        kwargs["init_policy"] = a.init_policy
    out = _out_folder("recover", a.ckpt, a.out)  # made when the policy is saved: a failed run leaves none
    try:
        with trusting(_trust_list(a.trust)):
            res = recover_from_checkpoint(a.ckpt, out=out, eval_episodes=a.episodes, **kwargs)
    except ValueError as e:
        raise SystemExit(f"reirl recover: {e}") from None
    _link_if_run(out, a.out)
    where = f"wrote {out}/ (policy.pt, config.json, recover.json)" + ("" if a.out else f"; {out.parent / 'last'} -> {out.name}")
    if a.json:  # stdout stays one JSON document; where it was saved goes to stderr
        print(json.dumps(res.summary()))
        print(where, file=sys.stderr)
    else:
        print(res.report())
        print(where)
    return 0


_TABULAR_OPTIONS = {"seeds", "samples", "demos", "seed", "out", "quick", "methods", "features", "reirl_optimizer",
                    "reirl_steps", "reirl_step_size", "reirl_l2", "hoeffding_delta"}
REPRODUCE_OPTIONS: dict[str, set[str]] = {
    "racetrack": _TABULAR_OPTIONS - {"features"}, "racetrack_long": _TABULAR_OPTIONS - {"features"},
    "gridworld": _TABULAR_OPTIONS,
    "ball_in_cup": {"seeds", "samples", "seed", "out", "quick"},
    "control": {"seeds", "seed", "out", "quick", "methods"},
    "locomotion": {"seeds", "seed", "out", "quick", "methods", "from_scratch"},
}
"""The options each benchmark of ``reirl reproduce`` uses; any other given option is an error."""


def _given_options(parser: argparse.ArgumentParser, argv: list[str]) -> dict[str, str]:
    """``{dest: flag}`` of the options written on the command line (not their defaults)."""
    out = {}
    for token in argv:
        flag = token.split("=", 1)[0]
        action = parser._option_string_actions.get(flag)
        if action is not None and action.dest != "help":
            out[action.dest] = flag
    return out


def _methods(text: str, known: tuple[str, ...], benchmark: str) -> tuple[str, ...]:
    methods = tuple(m.strip() for m in text.split(",") if m.strip())
    unknown = [m for m in methods if m not in known]
    if unknown or not methods:
        raise UserError(f"reproduce {benchmark} --methods: unknown method(s) {unknown or [text]}; choose from "
                        f"{', '.join(known)} (comma-separated).")
    return methods


def _reproduce(argv: list[str]) -> int:
    parser = build_parser("reproduce")
    a = parser.parse_args(argv)
    _check_out_arg(a.out)
    if a.benchmark not in REPRODUCIBLE:
        raise SystemExit(f"reirl reproduce: unknown benchmark {a.benchmark!r}; known: {', '.join(REPRODUCIBLE)}")
    unused = {d: f for d, f in _given_options(parser, argv).items() if d not in REPRODUCE_OPTIONS[a.benchmark]}
    if unused:
        used = sorted("--" + d.replace("_", "-") for d in REPRODUCE_OPTIONS[a.benchmark])
        raise UserError(f"reproduce {a.benchmark} does not use {', '.join(sorted(unused.values()))}; it takes "
                        f"{', '.join(used)}. Remove the option (it would be ignored).")
    samples = a.samples
    from reirl_torch import runs

    out = Path(a.out) if a.out else runs.run_dir("reproduce", a.benchmark, create=True)
    try:
        _run_reproduction(a, out, samples)
    except BaseException:
        if not a.out and out.is_dir() and not any(out.iterdir()):  # a failed start leaves no empty run folder
            out.rmdir()
            _remove_empty_parents(out)
        raise
    if not a.out:
        runs.link_latest(out)
    written = ", ".join(sorted(p.name for p in out.iterdir() if p.is_file()))
    print(f"wrote {out}/ ({written})" + ("" if a.out else f"; {out.parent / 'last'} -> {out.name}"))
    return 0


def _run_reproduction(a: argparse.Namespace, out: Path, samples) -> None:
    kw: dict = {"seed": a.seed, "out": str(out), "quick": a.quick}
    if a.seeds is not None:
        kw["seeds"] = a.seeds
    if samples is not None:
        kw["samples"] = samples
    if a.benchmark == "control":
        from reirl_torch.reproduce.control import METHODS as CONTROL_METHODS, reproduce_control

        methods = _methods(a.methods, CONTROL_METHODS, "control") if a.methods else CONTROL_METHODS
        with _lightning_silenced():
            records = reproduce_control(seeds=a.seeds or (2 if a.quick else 5), seed=a.seed, out=out, methods=methods,
                                        frames=4096 if a.quick else None)
        if records:  # the records of every (task, method, seed) the run holds
            print(format_normalized_summary(records, "control"))
    elif a.benchmark == "locomotion":
        from reirl_torch.reproduce.locomotion import (
            CONTROL_METHODS, LOCOMOTION_METHODS, QUICK, TUNED_METHODS, reproduce_locomotion)

        methods = (_methods(a.methods, LOCOMOTION_METHODS + CONTROL_METHODS + TUNED_METHODS, "locomotion") if a.methods
                   else LOCOMOTION_METHODS)
        settings = dict(QUICK) if a.quick else None
        if a.from_scratch:
            settings = {**(settings or {}), "warm_start": None}
        with _lightning_silenced():
            records = reproduce_locomotion(seeds=a.seeds or (1 if a.quick else 5), seed=a.seed, out=out,
                                           methods=methods, settings=settings)
        if records:  # the records of every (task, method, seed) the run holds
            print(format_normalized_summary(records, "locomotion"))
    elif a.benchmark == "ball_in_cup":
        from reirl_torch.reproduce.ball_in_cup import reproduce_ball_in_cup

        reproduce_ball_in_cup(**kw)  # prints its table (format_table)
    else:
        from reirl_torch.reproduce.tabular import reproduce_tabular

        reirl = {k: v for k, v in {"optimizer": a.reirl_optimizer, "steps": a.reirl_steps, "step_size": a.reirl_step_size,
                                   "l2": a.reirl_l2, "hoeffding_delta": a.hoeffding_delta}.items() if v is not None}
        if a.methods:
            from reirl_torch.reproduce.tabular import METHODS as TABULAR_METHODS

            kw["methods"] = _methods(a.methods, TABULAR_METHODS, a.benchmark)
        reproduce_tabular(a.benchmark, demos=a.demos, features=a.features, reirl=reirl, **kw)


COMMANDS = {"fit": _fit, "evaluate": _evaluate, "recover": _recover, "reproduce": _reproduce}


import errno as _errno

_USER_OS_ERRORS = {
    _errno.ENOSPC: "the disk is full: free space or write elsewhere (--trainer.default_root_dir DIR / --out DIR)",
    _errno.EDQUOT: "the disk quota is exhausted: free space or write elsewhere (--trainer.default_root_dir DIR / --out DIR)",
    _errno.EACCES: "permission denied: choose a folder you can write (--trainer.default_root_dir DIR / --out DIR)",
    _errno.EPERM: "operation not permitted: choose a folder you can write (--trainer.default_root_dir DIR / --out DIR)",
    _errno.EROFS: "the filesystem is read-only: write elsewhere (--trainer.default_root_dir DIR / --out DIR)",
    _errno.ENOENT: "no such file or folder: check the path",
    _errno.ENOTDIR: "a path component is a file, not a folder: check the path",
    _errno.EISDIR: "a folder is where a file is expected: check the path",
    _errno.EEXIST: "a file is where a folder is expected: give a folder path that is free or a folder",
    _errno.ENAMETOOLONG: "a file or folder name is too long: use a shorter name (--name / --out)",
    _errno.ELOOP: "a symlink on the path leads back to itself: remove the link or use another path",
}


def _one_line(e: BaseException) -> str:
    return " ".join(str(e).split()) or type(e).__name__


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``reirl``. A user error (:class:`reirl_torch.validation.UserError`, and ``ValueError`` /
    ``TypeError`` from validation; a disk that is full, read-only or not writable) becomes one line,
    ``reirl <command>: <message>``, on stderr (``SystemExit``, exit status 1). Anything else is a bug: one
    line saying so (exit status 1), its traceback behind ``REIRL_TRACEBACK=1`` (which re-raises every error
    with its traceback). A fit stopped by SIGTERM / Ctrl-C exits 143 / 130 after saying how to resume.
    Argument errors are argparse's / LightningCLI's (exit status 2)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help"):
        print(__doc__)
        return 0
    cmd, rest = argv[0], argv[1:]
    if cmd not in COMMANDS:
        raise SystemExit(f"reirl: unknown command {cmd!r}; commands: {', '.join(COMMANDS)}")
    try:
        return COMMANDS[cmd](rest)
    except _Interrupted as e:
        print(f"reirl {cmd}: {e}", file=sys.stderr)
        raise SystemExit(e.status) from None
    except (UserError, ValueError, TypeError) as e:  # user errors: validation's UserError (and ValueError/TypeError)
        if os.environ.get("REIRL_TRACEBACK"):
            raise
        raise SystemExit(f"reirl {cmd}: {_one_line(e)}") from None  # printed as one line on stderr, exit status 1
    except OSError as e:
        if os.environ.get("REIRL_TRACEBACK"):
            raise
        if e.errno in _USER_OS_ERRORS:  # the machine refused a write/read the user asked for
            where = f" {e.filename}" if e.filename else ""
            raise SystemExit(f"reirl {cmd}: cannot write or read{where}: {e.strerror}; {_USER_OS_ERRORS[e.errno]}") from None
        raise SystemExit(f"reirl {cmd}: internal error ({type(e).__name__}: {_one_line(e)}); this is a bug: rerun "
                         "with REIRL_TRACEBACK=1 for the traceback and report it.") from None
    except (KeyboardInterrupt, SystemExit):
        raise
    except Exception as e:  # noqa: BLE001 - a genuine bug: its traceback is kept behind REIRL_TRACEBACK=1
        if os.environ.get("REIRL_TRACEBACK"):
            raise
        raise SystemExit(f"reirl {cmd}: internal error ({type(e).__name__}: {_one_line(e)}); this is a bug: rerun "
                         "with REIRL_TRACEBACK=1 for the traceback and report it.") from None


if __name__ == "__main__":
    raise SystemExit(main())
