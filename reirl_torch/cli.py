"""The ``reirl`` command line.

    reirl fit --config recipes/racetrack.yaml   # LightningCLI: fit theta, checkpoints, CSV/TensorBoard logs
    reirl fit racetrack                         # the same, by recipe name
    reirl fit --config ... --ckpt_path runs/racetrack/checkpoints/last.ckpt   # resume an interrupted fit
    reirl evaluate --ckpt checkpoints/racetrack.ckpt   # the paper's metrics of a fitted reward
    reirl recover --ckpt checkpoints/racetrack.ckpt --out runs/recover   # PPO on the fitted reward; true return
    reirl reproduce racetrack|racetrack_long|gridworld|ball_in_cup|control [--seeds S] [--samples 10,20,...] [--out DIR]
        (tabular: [--methods ...] [--features classes|onehot|spatial] [--reirl-optimizer lbfgs|subgradient]
         [--reirl-steps K] [--reirl-step-size A] [--reirl-l2 L] [--hoeffding-delta D])
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

__all__ = ["main", "recipe_dirs", "resolve_recipe"]

REPRODUCIBLE = ("racetrack", "racetrack_long", "gridworld", "ball_in_cup", "control")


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


def _ckpt_path_arg(argv: list[str]) -> str | None:
    """The value of ``--ckpt_path X`` / ``--ckpt_path=X`` in a fit command line (the last one wins)."""
    value = None
    for i, a in enumerate(argv):
        if a == "--ckpt_path" and i + 1 < len(argv):
            value = argv[i + 1]
        elif a.startswith("--ckpt_path="):
            value = a.split("=", 1)[1]
    return value


def check_resume_checkpoint(path: str | None) -> None:
    """``reirl fit --ckpt_path``: refuse URLs and corrupt/truncated files and check the stored hparams,
    before Lightning touches the file (it is then read by ``AtomicCheckpointIO``, ``weights_only=True``).

    Raises:
        ValueError: naming the file and what is wrong.
    """
    from reirl_torch.checkpoints import is_lightning_alias, read_checkpoint
    from reirl_torch.validation import check_hparams

    if path is None or path.lower() in ("null", "none", "") or is_lightning_alias(path):
        return
    ckpt = read_checkpoint(path, name="--ckpt_path")
    hp = ckpt.get("hyper_parameters")
    if hp is None or not isinstance(ckpt.get("state_dict"), dict):
        raise ValueError(f"--ckpt_path {path} is not a Lightning checkpoint of a fit (no 'state_dict'/'hyper_parameters').")
    from reirl_torch.lightning import REIRLModule

    check_hparams({k: v for k, v in dict(hp).items() if not str(k).startswith("_")} if isinstance(hp, dict) else hp,
                  REIRLModule.__init__, where=f"--ckpt_path {path}: ")


def _fit(argv: list[str]) -> int:
    from lightning.pytorch.cli import LightningCLI

    from reirl_torch.lightning import REIRLDataModule, REIRLModule

    if argv and not argv[0].startswith("-"):  # `reirl fit racetrack ...`
        argv = ["--config", str(resolve_recipe(argv[0])), *argv[1:]]
    if "--config" in argv:
        i = argv.index("--config")
        if i + 1 < len(argv):
            argv[i + 1] = str(resolve_recipe(argv[i + 1]))
    try:
        check_resume_checkpoint(_ckpt_path_arg(argv))
    except (TypeError, ValueError) as e:
        raise SystemExit(f"reirl fit: {e}") from None
    class _CLI(LightningCLI):
        def add_arguments_to_parser(self, parser):  # one env setting drives data and model
            parser.link_arguments("data.env", "model.env")
            parser.link_arguments("data.env_kwargs", "model.env_kwargs")

    _CLI(
        REIRLModule,
        REIRLDataModule,
        args=["fit", *argv],
        seed_everything_default=0,
        save_config_kwargs={"overwrite": True},
        trainer_defaults={"accelerator": "cpu", "devices": 1, "deterministic": True, "log_every_n_steps": 1, "max_epochs": 20},
    )
    return 0


def _evaluate(argv: list[str]) -> int:
    p = argparse.ArgumentParser(prog="reirl evaluate", description="The paper's metrics of a fitted reward checkpoint.")
    p.add_argument("--ckpt", required=True, help="local REIRLModule checkpoint (.ckpt) to evaluate")
    p.add_argument("--trials", type=_int_at_least(1, "--trials"), default=None, help="evaluation trials (default: the paper's 1000)")
    p.add_argument("--seed", type=_int_at_least(0, "--seed"), default=0)
    p.add_argument("--json", action="store_true", help="print JSON only")
    a = p.parse_args(argv)
    from reirl_torch.evaluation import evaluate_checkpoint

    try:
        res = evaluate_checkpoint(a.ckpt, num_trials=a.trials, seed=a.seed)
    except ValueError as e:
        raise SystemExit(f"reirl evaluate: {e}") from None
    if a.json:
        print(json.dumps(res))
    else:
        for k, v in res.items():
            print(f"{k:>20}: {v}")
    return 0


def _recover(argv: list[str]) -> int:
    p = argparse.ArgumentParser(
        prog="reirl recover",
        description="Train a PPO policy on a fitted reward; report its true return next to the expert's and random's.",
    )
    p.add_argument("--ckpt", required=True, help="local REIRLModule checkpoint (.ckpt) of the learned reward")
    p.add_argument("--out", default=None, help="folder for policy.pt (weights-only, with its config) and recover.json")
    p.add_argument("--frames", type=_int_at_least(1, "--frames"), default=None, help="PPO budget in env steps (default: the env's preset)")
    p.add_argument("--episodes", type=_int_at_least(1, "--episodes"), default=None, help="evaluation episodes (default: 10; 100 on tabular envs)")
    p.add_argument("--seed", type=_int_at_least(0, "--seed"), default=0)
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    a = p.parse_args(argv)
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
    p = argparse.ArgumentParser(prog="reirl reproduce", description="Regenerate the paper's figures.")
    p.add_argument("benchmark", help=f"one of {', '.join(REPRODUCIBLE)}")
    from reirl_torch.validation import check_samples_list

    p.add_argument("--seeds", type=_int_at_least(1, "--seeds"), default=None, help="number of seeds (default: 5 tabular, 3 ball_in_cup)")
    p.add_argument("--samples", type=_arg(check_samples_list), default=None, help="comma-separated numbers of sampled trajectories, e.g. 10,20,50")
    p.add_argument("--demos", type=_int_at_least(1, "--demos"), default=10, help="expert demonstrations (tabular)")
    p.add_argument("--seed", type=_int_at_least(0, "--seed"), default=0, help="base seed; run i uses BASE + i")
    p.add_argument("--out", type=str, default=None, help="output folder (default runs/<benchmark>)")
    p.add_argument("--quick", action="store_true", help="tiny smoke run")
    p.add_argument("--methods", type=str, default=None, help="tabular: comma-separated subset of the methods")
    p.add_argument("--features", type=str, default="classes", help="gridworld learner features: classes|onehot|spatial")
    p.add_argument("--reirl-optimizer", type=str, default=None, help="tabular RE-IRL: lbfgs|subgradient")
    p.add_argument("--reirl-steps", type=int, default=None, help="tabular RE-IRL subgradient: number of Eq. 8 steps")
    p.add_argument("--reirl-step-size", type=float, default=None, help="tabular RE-IRL subgradient: fixed step size")
    p.add_argument("--reirl-l2", type=float, default=None, help="tabular RE-IRL: l2 prior weight")
    p.add_argument("--hoeffding-delta", type=float, default=None, help="tabular RE-IRL: epsilon from Hoeffding with this delta")
    a = p.parse_args(argv)
    if a.benchmark not in REPRODUCIBLE:
        raise SystemExit(f"reirl reproduce: unknown benchmark {a.benchmark!r}; known: {', '.join(REPRODUCIBLE)}")
    samples = a.samples
    out = a.out or f"runs/{a.benchmark}"
    kw: dict = {"seed": a.seed, "out": out, "quick": a.quick}
    if a.seeds is not None:
        kw["seeds"] = a.seeds
    if samples is not None:
        kw["samples"] = samples
    if a.benchmark == "control":
        from reirl_torch.reproduce.control import reproduce_control

        reproduce_control(seeds=a.seeds or (2 if a.quick else 5), seed=a.seed, out=out,
                          frames=4096 if a.quick else None)
    elif a.benchmark == "ball_in_cup":
        from reirl_torch.reproduce.ball_in_cup import reproduce_ball_in_cup

        reproduce_ball_in_cup(**kw)
    else:
        from reirl_torch.reproduce.tabular import reproduce_tabular

        reirl = {k: v for k, v in {"optimizer": a.reirl_optimizer, "steps": a.reirl_steps, "step_size": a.reirl_step_size,
                                   "l2": a.reirl_l2, "hoeffding_delta": a.hoeffding_delta}.items() if v is not None}
        if a.methods:
            kw["methods"] = tuple(m.strip() for m in a.methods.split(","))
        try:
            reproduce_tabular(a.benchmark, demos=a.demos, features=a.features, reirl=reirl, **kw)
        except ValueError as e:
            raise SystemExit(f"reirl reproduce: {e}") from None
    return 0


COMMANDS = {"fit": _fit, "evaluate": _evaluate, "recover": _recover, "reproduce": _reproduce}


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help"):
        print(__doc__)
        return 0
    cmd, rest = argv[0], argv[1:]
    if cmd not in COMMANDS:
        raise SystemExit(f"reirl: unknown command {cmd!r}; commands: {', '.join(COMMANDS)}")
    return COMMANDS[cmd](rest)


if __name__ == "__main__":
    raise SystemExit(main())
