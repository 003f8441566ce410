"""The argparse side of ``reirl evaluate | recover | reproduce`` (``fit`` is LightningCLI's): the value
types built from :mod:`reirl_torch.validation`'s checks, a parser whose bad values are one line, and
:func:`build_parser`.

Example:
    >>> build_parser("evaluate").parse_args(["--ckpt", "checkpoints/racetrack.ckpt", "--trials", "20"]).trials
    20
"""

from __future__ import annotations

import argparse

__all__ = ["build_parser", "REPRODUCIBLE", "CKPT_HELP", "TRUST_HELP"]

REPRODUCIBLE = ("racetrack", "racetrack_long", "gridworld", "ball_in_cup", "control", "locomotion")
CKPT_HELP = (
    "a REIRLModule checkpoint: a local .ckpt file written by `reirl fit` (e.g. runs/fit/racetrack/last.ckpt, "
    "the newest fit) or a shipped one (checkpoints/racetrack.ckpt); loaded with weights_only=True"
)
TRUST_HELP = ("also trust classes from MODULE (repeatable or comma-separated; reirl_torch is always trusted; "
              "REIRL_TRUSTED_MODULES=a,b does the same for every command)")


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
    def parse(text: str) -> int:
        from reirl_torch.validation import check_int, check_trajectory_budget  # (on use: a parser loads no torch)

        try:
            value = int(text)
        except ValueError:
            raise ValueError(f"{name} must be an integer, got {text!r}.") from None
        value = check_int(value, name, minimum=minimum, maximum=maximum)
        check_trajectory_budget(value, None, f"{name} {value}")  # a count this machine could never hold
        return value

    return _arg(parse)


def _positive_real_arg(name: str):
    def parse(text: str) -> float:
        from reirl_torch.validation import check_real

        try:
            value = float(text)
        except ValueError:
            raise ValueError(f"{name} must be a number, got {text!r}.") from None
        return check_real(value, name, low=0.0, low_open=True)

    return _arg(parse)


def _finite_arg(name: str):
    def parse(text: str) -> float:
        import math

        try:
            value = float(text)
        except ValueError:
            raise ValueError(f"{name} must be a number, got {text!r}.") from None
        if not math.isfinite(value):
            raise ValueError(f"{name} must be a finite number, got {text!r}.")
        return value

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
        p.add_argument("--against", default=None, metavar="CKPT2",
                       help="another fit of the same env: also print the EPIC distance between the two learned rewards")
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
        p.add_argument("--expert-return", type=_finite_arg("--expert-return"), default=None, metavar="R",
                       help="the expert's mean return, to normalize by (default: the env's expert policy, else the "
                            "mean return of the fit's demonstrations when they carry rewards)")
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
        def check_samples_list(text: str):
            from reirl_torch.validation import check_samples_list as check

            return check(text)

        p.add_argument("--seeds", type=_int_at_least(1, "--seeds"), default=None, help="number of seeds (default: 5 tabular, 5 ball_in_cup)")
        p.add_argument("--samples", type=_arg(check_samples_list), default=None, help="comma-separated numbers of sampled trajectories, e.g. 10,20,50")
        p.add_argument("--demos", type=_int_at_least(1, "--demos"), default=10, help="expert demonstrations (tabular)")
        p.add_argument("--seed", type=_seed_arg, default=0, help="base seed; run i uses BASE + i")
        p.add_argument("--out", type=str, default=None,
                       help="output folder (default: runs/reproduce/<benchmark>/version_<k>, a new k per run)")
        p.add_argument("--quick", action="store_true", help="tiny smoke run")
        p.add_argument("--methods", type=str, default=None, help="tabular, control, locomotion: comma-separated subset of the methods")
        p.add_argument("--features", type=_choice_arg("--features", ("classes", "onehot", "spatial")), default="classes", help="gridworld learner features: classes|onehot|spatial")
        p.add_argument("--reirl-optimizer", type=_choice_arg("--reirl-optimizer", ("lbfgs", "subgradient")), default=None, help="tabular RE-IRL: lbfgs|subgradient")
        p.add_argument("--reirl-steps", type=_int_at_least(1, "--reirl-steps", maximum=10**7), default=None, help="tabular RE-IRL subgradient: number of Eq. 8 steps")
        p.add_argument("--reirl-step-size", type=_positive_real_arg("--reirl-step-size"), default=None, help="tabular RE-IRL subgradient: fixed step size")
        p.add_argument("--reirl-l2", type=float, default=None, help="tabular RE-IRL: l2 prior weight")
        p.add_argument("--hoeffding-delta", type=float, default=None, help="tabular RE-IRL: epsilon from Hoeffding with this delta")
        return p
    raise ValueError(f"no argparse parser for command {command!r}; commands with one: evaluate, recover, reproduce "
                     "(fit's parser is LightningCLI's: `reirl fit --help-all`)")
