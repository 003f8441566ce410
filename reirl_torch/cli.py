"""The ``reirl`` command line.

    reirl fit racetrack                         # LightningCLI: fit theta, checkpoints, CSV/TensorBoard logs
    reirl fit --config recipes/racetrack.yaml   # the same, by file
    reirl fit racetrack --ckpt_path runs/fit/racetrack/last.ckpt   # resume (continue) the newest fit
    reirl fit racetrack --ckpt_path runs/fit/racetrack/last.ckpt --trainer.max_epochs 40   # train further
    reirl evaluate --ckpt runs/fit/racetrack/last.ckpt   # the paper's metrics of a fitted reward
    reirl recover --ckpt checkpoints/racetrack.ckpt      # PPO policy recovery from a fitted reward
    reirl recover --ckpt checkpoints/racetrack.ckpt --out runs/recover   # PPO on the fitted reward; true return
    reirl reproduce racetrack|racetrack_long|gridworld|ball_in_cup|control|locomotion [--seeds S] [--samples 10,20,...] [--out DIR]
        (tabular: [--methods ...] [--features classes|onehot|spatial] [--reirl-optimizer lbfgs|subgradient]
         [--reirl-steps K] [--reirl-step-size A] [--reirl-l2 L] [--hoeffding-delta D])

Every command writes under runs/<command>/<name>/version_<k>/ (a new k per run; runs/<command>/<name>/last
links the newest; with --trainer.default_root_dir D, D/fit/<name>/version_<k>/) and prints where it wrote.
User errors are one line on stderr, `reirl <command>: <message>` (REIRL_TRACEBACK=1 shows the traceback).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import warnings
from pathlib import Path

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


def _int_at_least(minimum: int, name: str):
    from reirl_torch.validation import check_int

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise ValueError(f"{name} must be an integer, got {text!r}.") from None
        return check_int(value, name, minimum=minimum)

    return _arg(parse)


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
    try:
        return int(ckpt["loops"]["fit_loop"]["epoch_progress"]["current"]["completed"])
    except (KeyError, TypeError, ValueError):
        return int(ckpt.get("epoch", -1)) + 1


_RUN_FOLDER_VAR = "REIRL_RUN_FOLDER"


def _fit_cli_class():
    from lightning.pytorch.callbacks import ModelCheckpoint
    from lightning.pytorch.cli import LightningCLI

    from reirl_torch import runs

    class RunCheckpoint(ModelCheckpoint):
        """``version_<k>/last.ckpt`` after every epoch, and ``runs/fit/<name>/last.ckpt`` linked to it."""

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

        def add_arguments_to_parser(self, parser):  # one env setting drives data and model
            parser.link_arguments("data.env", "model.env")
            parser.link_arguments("data.env_kwargs", "model.env_kwargs")

        def _parse_ckpt_path(self) -> None:
            """Lightning's own version merges the file's hyperparameters into the model config (which would let
            a file set ``trusted_modules``); ours checks the file first and never takes its trust list."""
            sub = self.config.get("subcommand")
            path = self.config[sub].get("ckpt_path") if sub else None
            if not path or self.check_only:  # check_fit_args parses the command line only
                return
            hp = check_resume_checkpoint(str(path), self.config[sub].model.get("trusted_modules"))
            if hp:
                self.config = self.parser.parse_object({sub: {"model": hp}}, self.config)

        def before_instantiate_classes(self) -> None:
            if self.check_only:  # arguments parsed and validated: stop before building anything
                raise _ParsedOK
            cfg = self.config[self.subcommand]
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
            else:
                self.run_folder = runs.run_dir("fit", name, root=root, version=version)
                os.environ[_RUN_FOLDER_VAR] = str(self.run_folder)  # inherited by the workers Lightning launches
            cfg.trainer.default_root_dir = str(self.run_folder)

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
            return self._instantiate_trainer({**trainer_cfg, **kwargs}, extra)

        def fit(self, model, **kwargs):
            if self.nothing_to_do:
                print(self.nothing_to_do)
                return
            if self.resumed:  # the earlier metrics.csv was set aside and is merged back below
                warnings.filterwarnings("ignore", message=r"Experiment logs directory .* exists and is not empty")
            self.trainer.fit(model, **kwargs)
            if self.trainer.is_global_zero:  # under DDP every rank runs this; one merges and reports
                _merge_metrics(self.run_folder)
                _report_fit(self.run_folder, model)

    return ReirlCLI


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
    print(f"wrote {folder}/ (last.ckpt, metrics.csv, config.yaml, TensorBoard events); {link} -> {folder.name}/last.ckpt")
    print(f"next: reirl evaluate --ckpt {link}")


def _print_trust(model) -> None:
    """The fit's trust diagnostics (reirl_torch.objectives.diagnostics) and the auto-regularization choice."""
    d = getattr(model, "fit_diagnostics", None)
    if d is not None:
        print(f"fit: {d.status} (bounded={d.bounded}, optimality_residual={d.optimality_residual:.3g} "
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


def check_fit_args(argv: list[str]) -> None:
    """Parse and validate ``reirl fit`` arguments as ``reirl fit`` would, building and running nothing.

    Raises:
        SystemExit: with LightningCLI's message when an argument is wrong.
    """
    argv, name = _fit_argv(argv)
    try:
        _run_fit_cli(argv, run_name=name, check_only=True)
    except _ParsedOK:
        return


def _run_fit_cli(argv: list[str], run_name: str | None = None, check_only: bool = False):
    from reirl_torch.lightning import REIRLDataModule, REIRLModule

    cls = _fit_cli_class()
    cls.run_name, cls.check_only = run_name, check_only
    # `args` below come from this command line, so LightningCLI's "args and sys.argv both given" warning is
    # noise here; sys.argv itself must stay as it is (Lightning's DDP launcher re-runs it for the workers)
    warnings.filterwarnings("ignore", message=r"LightningCLI's args parameter is intended to run from within Python")
    return cls(
        REIRLModule,
        REIRLDataModule,
        args=["fit", *argv],
        seed_everything_default=0,
        save_config_kwargs={"overwrite": True},
        trainer_defaults={"accelerator": "cpu", "devices": 1, "deterministic": True, "log_every_n_steps": 1, "max_epochs": 20},
    )


def _fit(argv: list[str]) -> int:
    _quiet_lightning()
    argv, name = _fit_argv(argv)
    _run_fit_cli(argv, run_name=name)
    return 0


def _trust_list(values: list[str] | None) -> list[str]:
    return [t.strip() for v in values or [] for t in v.split(",") if t.strip()]


def build_parser(command: str) -> argparse.ArgumentParser:
    """The argparse parser of ``reirl evaluate | recover | reproduce`` (``fit`` is LightningCLI's)."""
    if command == "evaluate":
        p = argparse.ArgumentParser(prog="reirl evaluate", allow_abbrev=False, description="The paper's metrics of a fitted reward checkpoint.")
        p.add_argument("--ckpt", required=True, help=CKPT_HELP)
        p.add_argument("--trials", type=_int_at_least(1, "--trials"), default=None, help="evaluation trials (default: the paper's 1000)")
        p.add_argument("--horizon", type=_int_at_least(1, "--horizon"), default=None,
                       help="steps per trial (default: the paper's, 50 racetrack / 100 gridworld; required for other envs)")
        p.add_argument("--seed", type=_int_at_least(0, "--seed"), default=0)
        p.add_argument("--trust", action="append", metavar="MODULE",
                       help="also trust feature classes from MODULE (repeatable or comma-separated; reirl_torch is always "
                            "trusted; REIRL_TRUSTED_MODULES=a,b does the same for every command)")
        p.add_argument("--json", action="store_true", help="print JSON only")
        return p
    if command == "recover":
        p = argparse.ArgumentParser(
            prog="reirl recover", allow_abbrev=False,
            description="Train a PPO policy on a fitted reward; report its true return next to the expert's and random's.",
        )
        p.add_argument("--ckpt", required=True, help=CKPT_HELP + " (custom feature modules: REIRL_TRUSTED_MODULES=my_pkg)")
        p.add_argument("--out", default=None, help="folder for policy.pt (weights-only, with its config) and recover.json")
        p.add_argument("--frames", type=_int_at_least(1, "--frames"), default=None, help="PPO budget in env steps (default: the env's preset)")
        p.add_argument("--episodes", type=_int_at_least(1, "--episodes"), default=None, help="evaluation episodes (default: 10; 100 on tabular envs)")
        p.add_argument("--seed", type=_int_at_least(0, "--seed"), default=0)
        p.add_argument("--quiet", action="store_true", help="no progress bar")
        p.add_argument("--json", action="store_true", help="print the summary as JSON")
        return p
    if command == "reproduce":
        p = argparse.ArgumentParser(prog="reirl reproduce", allow_abbrev=False, description="Regenerate the paper's figures.")
        p.add_argument("benchmark", help=f"one of {', '.join(REPRODUCIBLE)}")
        from reirl_torch.validation import check_samples_list

        p.add_argument("--seeds", type=_int_at_least(1, "--seeds"), default=None, help="number of seeds (default: 5 tabular, 3 ball_in_cup)")
        p.add_argument("--samples", type=_arg(check_samples_list), default=None, help="comma-separated numbers of sampled trajectories, e.g. 10,20,50")
        p.add_argument("--demos", type=_int_at_least(1, "--demos"), default=10, help="expert demonstrations (tabular)")
        p.add_argument("--seed", type=_int_at_least(0, "--seed"), default=0, help="base seed; run i uses BASE + i")
        p.add_argument("--out", type=str, default=None,
                       help="output folder (default: runs/reproduce/<benchmark>/version_<k>, a new k per run)")
        p.add_argument("--quick", action="store_true", help="tiny smoke run")
        p.add_argument("--methods", type=str, default=None, help="tabular, locomotion: comma-separated subset of the methods")
        p.add_argument("--from-scratch", action="store_true",
                       help="locomotion: PPO rows start from a fresh actor instead of the BC actor (rows <method>_scratch)")
        p.add_argument("--features", type=str, default="classes", help="gridworld learner features: classes|onehot|spatial")
        p.add_argument("--reirl-optimizer", type=str, default=None, help="tabular RE-IRL: lbfgs|subgradient")
        p.add_argument("--reirl-steps", type=int, default=None, help="tabular RE-IRL subgradient: number of Eq. 8 steps")
        p.add_argument("--reirl-step-size", type=float, default=None, help="tabular RE-IRL subgradient: fixed step size")
        p.add_argument("--reirl-l2", type=float, default=None, help="tabular RE-IRL: l2 prior weight")
        p.add_argument("--hoeffding-delta", type=float, default=None, help="tabular RE-IRL: epsilon from Hoeffding with this delta")
        return p
    raise ValueError(f"no argparse parser for command {command!r}; commands: {', '.join(COMMANDS)}")


def _evaluate(argv: list[str]) -> int:
    a = build_parser("evaluate").parse_args(argv)
    from reirl_torch.evaluation import evaluate_checkpoint

    res = evaluate_checkpoint(a.ckpt, num_trials=a.trials, horizon=a.horizon, seed=a.seed, trusted_modules=_trust_list(a.trust))
    if a.json:
        print(json.dumps(res))
    else:
        for k, v in res.items():
            print(f"{k:>20}: {v}")
    return 0


def _recover(argv: list[str]) -> int:
    a = build_parser("recover").parse_args(argv)
    from reirl_torch.ppo import recover_from_checkpoint

    kwargs: dict = {"seed": a.seed, "progress": not a.quiet}
    if a.frames is not None:
        kwargs["total_frames"] = a.frames
    try:
        res = recover_from_checkpoint(a.ckpt, out=a.out, eval_episodes=a.episodes, **kwargs)
    except ValueError as e:
        raise SystemExit(f"reirl recover: {e}") from None
    if a.json:
        print(json.dumps(res.summary()))
    else:
        print(res.report())
        if a.out:
            print(f"saved {Path(a.out) / 'policy.pt'} and {Path(a.out) / 'recover.json'}")
    return 0


def _reproduce(argv: list[str]) -> int:
    a = build_parser("reproduce").parse_args(argv)
    if a.benchmark not in REPRODUCIBLE:
        raise SystemExit(f"reirl reproduce: unknown benchmark {a.benchmark!r}; known: {', '.join(REPRODUCIBLE)}")
    samples = a.samples
    from reirl_torch import runs

    out = Path(a.out) if a.out else runs.run_dir("reproduce", a.benchmark, create=True)
    kw: dict = {"seed": a.seed, "out": str(out), "quick": a.quick}
    if a.seeds is not None:
        kw["seeds"] = a.seeds
    if samples is not None:
        kw["samples"] = samples
    if a.benchmark == "control":
        from reirl_torch.reproduce.control import reproduce_control

        reproduce_control(seeds=a.seeds or (2 if a.quick else 5), seed=a.seed, out=out,
                          frames=4096 if a.quick else None)
    elif a.benchmark == "locomotion":
        from reirl_torch.reproduce.locomotion import LOCOMOTION_METHODS, QUICK, reproduce_locomotion

        methods = tuple(m.strip() for m in a.methods.split(",")) if a.methods else LOCOMOTION_METHODS
        settings = dict(QUICK) if a.quick else None
        if a.from_scratch:
            settings = {**(settings or {}), "warm_start": None}
        reproduce_locomotion(seeds=a.seeds or (1 if a.quick else 5), seed=a.seed, out=out, methods=methods,
                             settings=settings)
    elif a.benchmark == "ball_in_cup":
        from reirl_torch.reproduce.ball_in_cup import reproduce_ball_in_cup

        reproduce_ball_in_cup(**kw)  # prints its table (format_table)
    else:
        from reirl_torch.reproduce.tabular import reproduce_tabular

        reirl = {k: v for k, v in {"optimizer": a.reirl_optimizer, "steps": a.reirl_steps, "step_size": a.reirl_step_size,
                                   "l2": a.reirl_l2, "hoeffding_delta": a.hoeffding_delta}.items() if v is not None}
        if a.methods:
            kw["methods"] = tuple(m.strip() for m in a.methods.split(","))
        reproduce_tabular(a.benchmark, demos=a.demos, features=a.features, reirl=reirl, **kw)
    if not a.out:
        runs.link_latest(out)
    written = ", ".join(sorted(p.name for p in out.iterdir() if p.is_file()))
    print(f"wrote {out}/ ({written})" + ("" if a.out else f"; {out.parent / 'last'} -> {out.name}"))
    return 0


COMMANDS = {"fit": _fit, "evaluate": _evaluate, "recover": _recover, "reproduce": _reproduce}


def _one_line(e: BaseException) -> str:
    return " ".join(str(e).split()) or type(e).__name__


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``reirl``. A user error (``ValueError`` / ``TypeError`` from validation) becomes one line,
    ``reirl <command>: <message>``, on stderr (``SystemExit``, exit status 1); ``REIRL_TRACEBACK=1`` re-raises
    it with its traceback. Argument errors are argparse's / LightningCLI's (exit status 2)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help"):
        print(__doc__)
        return 0
    cmd, rest = argv[0], argv[1:]
    if cmd not in COMMANDS:
        raise SystemExit(f"reirl: unknown command {cmd!r}; commands: {', '.join(COMMANDS)}")
    try:
        return COMMANDS[cmd](rest)
    except (ValueError, TypeError) as e:
        if os.environ.get("REIRL_TRACEBACK"):
            raise
        raise SystemExit(f"reirl {cmd}: {_one_line(e)}") from None  # printed as one line on stderr, exit status 1


if __name__ == "__main__":
    raise SystemExit(main())
