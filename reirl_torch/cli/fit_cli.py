"""``reirl fit``'s LightningCLI: the run folder of a fit (reserved atomically, shared with the DDP workers),
the checks of ``--ckpt_path`` and ``--trainer.*`` before anything is built, the ``init_args`` overrides of
the spec-valued options, the metrics of a resumed fit merged into one file, and what a finished fit prints
(theta, the ``fit: ...`` trust line, where it wrote, the next command).

Example:
    >>> _completed_epochs({"epoch": 4})
    5
"""

from __future__ import annotations

import os
import re
import signal
import warnings
from pathlib import Path

from reirl_torch.errors import UserError

__all__ = ["check_resume_checkpoint", "verdict_line"]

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
                from reirl_torch.lightning.module import check_resumed_settings

                given = self.config[sub].model  # a changed --model.* is refused, not replaced by the file's value
                check_resumed_settings(hp, given.as_dict() if hasattr(given, "as_dict") else dict(given),
                                       f"--ckpt_path {path}")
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
            from lightning.pytorch.callbacks.progress.progress_bar import ProgressBar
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
            if trainer_cfg.get("enable_progress_bar") is not False and not any(isinstance(c, ProgressBar) for c in extra):
                extra.append(_short_progress_bar())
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


PROGRESS_METRICS = ("negative_dual", "ess", "theta_norm")
"""What the fit's progress bar shows (every diagnostic is in metrics.csv): few and short, so that the bar
stays on one line of an 80-column terminal instead of wrapping its metrics into a column."""


def _short_progress_bar():
    """Lightning's tqdm bar showing :data:`PROGRESS_METRICS` only, each to 4 significant digits, without the
    logger's ``v_num``. (Not Rich's: it gives its metrics the ~20 columns its bar leaves on an 80-column
    terminal and wraps them into a one-word column; tqdm keeps one line and trims to the terminal's width.)"""
    from lightning.pytorch.callbacks import TQDMProgressBar

    class ShortProgressBar(TQDMProgressBar):
        def get_metrics(self, trainer, pl_module):
            items = super().get_metrics(trainer, pl_module)
            return {k: f"{float(items[k]):.4g}" for k in PROGRESS_METRICS if k in items}

    return ShortProgressBar()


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

    trust = "".join(f" --trust {m}" for m in _extra_trusted(model))  # the modules this checkpoint needs again
    if getattr(model, "model", None) is not None or model.hparams.env in CHECKPOINT_EVALUATORS:
        print(f"next: reirl evaluate --ckpt {link}{trust}")  # an exact (tabular) model to plan with, or the env's own test
    else:  # no model to plan with: recover a policy with PPO, scored by the true return
        print(f"next: reirl recover --ckpt {link}{trust}")


def _extra_trusted(model) -> list[str]:
    """The modules beyond reirl_torch that this fit trusted (a ``next:`` command needs them again)."""
    from reirl_torch.features.factory import DEFAULT_TRUSTED_MODULES

    given = model.hparams.get("trusted_modules") or []
    return [m for m in given if m not in DEFAULT_TRUSTED_MODULES]


def _print_trust(model) -> None:
    """The fit's trust diagnostics (reirl_torch.objectives.diagnostics) and the auto-regularization choice."""
    d = getattr(model, "fit_diagnostics", None)
    if d is not None:
        print(verdict_line(d, model.hparams.get("ess_warn_fraction")))
    sel = getattr(model, "selection", None)
    if sel:
        c = sel["choice"]
        print(f"regularization=auto: l2={c['l2']:g}, epsilon_scale={c['epsilon_scale']:g} "
              f"(held-out score {c['mean']:.4g} +- {c['se']:.2g}; {sel['folds']}-fold, {len(sel['grid'])} settings)")


def verdict_line(d, floor: float | None = None) -> str:
    """The one ``fit: ...`` line of a fit: its verdict (:meth:`FitDiagnostics.verdict`), the figures behind it,
    and, when it is not a plain ``ok``, what is wrong and what to change, on the same line.

    Example:
        >>> from reirl_torch.objectives.diagnostics import FitDiagnostics
        >>> d = FitDiagnostics(bounded=True, hull_feasible=True, optimality_residual=0.694, tolerance=1e-5,
        ...                    converged=False, tilted_ess=40.0, max_weight=0.1, num_samples=200, theta_norm=1.0, attained=True)
        >>> verdict_line(d)[:86]
        'fit: unconverged (bounded=True, attained=True, optimality_residual=0.694 > 1e-05 (not '
    """
    from reirl_torch.objectives.diagnostics import TILTED_ESS_FLOOR

    floor = TILTED_ESS_FLOOR if floor is None else float(floor)  # (the fit's ess_warn_fraction when it has one)
    relation = f"<= {d.tolerance:g} (converged)" if d.converged else f"> {d.tolerance:g} (not converged)"
    line = (f"fit: {d.verdict(floor)} (bounded={d.bounded}, attained={d.attained}, optimality_residual="
            f"{d.optimality_residual:.3g} {relation}, tilted_ess={d.tilted_ess:.1f} of {d.num_samples}, "
            f"max_weight={d.max_weight:.3g})")
    if d.problem():
        return f"{line}: not a result: {d.problem()}"
    if d.low_ess(floor):
        return f"{line}: {d.low_ess_advice(floor)}."
    return line


class _ParsedOK(Exception):
    pass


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
