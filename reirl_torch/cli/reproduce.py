"""``reirl reproduce BENCHMARK``: which options each benchmark takes, the run folder, and the call into
:mod:`reirl_torch.reproduce` (with the closing table of the control and locomotion reproductions)."""

from __future__ import annotations

import argparse
from pathlib import Path

from reirl_torch.cli.common import _check_out_arg, _lightning_silenced, _remove_empty_parents
from reirl_torch.cli.parsers import REPRODUCIBLE, build_parser
from reirl_torch.errors import UserError

__all__ = ["format_normalized_summary", "REPRODUCE_OPTIONS"]

_TABULAR_OPTIONS = {"seeds", "samples", "demos", "seed", "out", "resume", "fresh", "quick", "methods", "features",
                    "reirl_optimizer", "reirl_steps", "reirl_step_size", "reirl_l2", "hoeffding_delta"}
REPRODUCE_OPTIONS: dict[str, set[str]] = {
    "racetrack": _TABULAR_OPTIONS - {"features"}, "racetrack_long": _TABULAR_OPTIONS - {"features"},
    "gridworld": _TABULAR_OPTIONS,
    "ball_in_cup": {"seeds", "samples", "seed", "out", "resume", "fresh", "quick"},
    "control": {"seeds", "seed", "out", "resume", "fresh", "quick", "methods"},
    "locomotion": {"seeds", "seed", "out", "resume", "fresh", "quick", "methods"},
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
    choice = parser.add_mutually_exclusive_group()  # what an --out folder that holds a run becomes (harness.claim_out)
    choice.add_argument("--resume", action="store_true", help="continue the --out folder's run (its settings must be these)")
    choice.add_argument("--fresh", action="store_true", help="move the --out folder's files to replaced_<k>/ and start over")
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
        from reirl_torch.reproduce.harness import out_choice

        with out_choice("resume" if a.resume else "fresh" if a.fresh else None):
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
        from reirl_torch.reproduce.locomotion import METHODS as LOCOMOTION_METHODS, reproduce_locomotion

        methods = _methods(a.methods, LOCOMOTION_METHODS, "locomotion") if a.methods else LOCOMOTION_METHODS
        with _lightning_silenced():  # prints its table (IQM with 95 % intervals per env and method)
            reproduce_locomotion(seeds=a.seeds, seed=a.seed, out=out, methods=methods, quick=a.quick)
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
