"""``reirl evaluate``: the paper's metrics of a fitted reward checkpoint, written to ``evaluate.json``."""

from __future__ import annotations

import json
import os
import sys

from reirl_torch.cli.common import _check_out_arg, _link_if_run, _out_folder, _trust_list, check_checkpoint_arg, format_metrics
from reirl_torch.cli.parsers import build_parser

def _evaluate(argv: list[str]) -> int:
    a = build_parser("evaluate").parse_args(argv)
    check_checkpoint_arg(a.ckpt, "evaluate")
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
        print(format_metrics(res))
        print(f"wrote {out / 'evaluate.json'}")
    return 0
