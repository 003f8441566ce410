"""``reirl recover``: a PPO policy for a fitted reward (``policy.pt``, ``config.json``, ``recover.json``)."""

from __future__ import annotations

import json
import sys

from reirl_torch.cli.common import _check_out_arg, _link_if_run, _out_folder, _trust_list, check_checkpoint_arg
from reirl_torch.cli.parsers import build_parser

def _recover(argv: list[str]) -> int:
    a = build_parser("recover").parse_args(argv)
    check_checkpoint_arg(a.ckpt, "recover")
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
    if a.expert_return is not None:
        kwargs["expert_return"] = a.expert_return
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
