"""``reirl evaluate``: the paper's metrics of a fitted reward checkpoint, and the reward's own (EPIC distance to the
true reward, behaviour ranking; ``--against`` another fit), written to ``evaluate.json``."""

from __future__ import annotations

import json
import os
import sys

from reirl_torch.cli.common import _check_out_arg, _link_if_run, _out_folder, _trust_list, check_checkpoint_arg, format_metrics
from reirl_torch.cli.parsers import build_parser

def _reward_recovery(a, res: dict) -> dict | None:
    """Add the fitted reward's own metrics to ``res`` (:func:`reirl_torch.reward_report.reward_report`): its EPIC
    distance to the true reward and its behaviour ranking (rank correlation) on an env with an exact model, and
    with ``--against`` its distance to another fit; returns the behaviours' returns (for evaluate.json)."""
    from reirl_torch.lightning import load_reirl_checkpoint
    from reirl_torch.reward_report import reward_report

    trusted = _trust_list(a.trust)
    if a.against is None and load_reirl_checkpoint(a.ckpt, trusted_modules=trusted).model is None:
        res["reward_recovery"] = "not measured here: the env has no exact model (reirl_torch.reward_metrics.epic_distance " \
                                 "takes a declared coverage)"
        return None
    rep = reward_report(a.ckpt, against=a.against, trusted_modules=trusted)
    for k in ("epic_to_true", "rank_correlation", "epic_between", "epic_coverage"):
        if k in rep:
            res[k] = rep[k]
    return rep["behaviour_returns"]


def _evaluate(argv: list[str]) -> int:
    a = build_parser("evaluate").parse_args(argv)
    check_checkpoint_arg(a.ckpt, "evaluate")
    _check_out_arg(a.out)
    if a.trials is not None and a.horizon is not None:
        from reirl_torch.validation import check_trajectory_budget

        check_trajectory_budget(a.trials, a.horizon, "--trials x --horizon")
    from reirl_torch.evaluation import evaluate_checkpoint

    options = {} if a.regime is None else {"regimes": [r for v in a.regime for r in v.split(",") if r]}
    if a.against is not None:
        check_checkpoint_arg(a.against, "evaluate")
    res = evaluate_checkpoint(a.ckpt, num_trials=a.trials, horizon=a.horizon, seed=a.seed, trusted_modules=_trust_list(a.trust),
                              **options)
    behaviours = _reward_recovery(a, res)
    out = _out_folder("evaluate", a.ckpt, a.out)
    out.mkdir(parents=True, exist_ok=True)
    record = {"checkpoint": str(a.ckpt), "trials": a.trials, "horizon": a.horizon, "seed": a.seed, **res,
              "behaviour_returns": behaviours}
    tmp = out / ".evaluate.json.tmp"
    tmp.write_text(json.dumps(record, indent=1))
    os.replace(tmp, out / "evaluate.json")
    _link_if_run(out, a.out)
    if a.json:  # stdout stays one JSON document; where it was saved goes to stderr
        print(json.dumps(res))
        print(f"wrote {out / 'evaluate.json'}", file=sys.stderr)
    else:
        print(format_metrics(res))
        print(f"wrote {out / 'evaluate.json'}")
    return 0
