"""The necessary condition of any IRL answer: under the learned reward, PPO started from the expert's policy should
not leave the expert's level (:func:`expert_start_stability`).

A reward the expert is optimal for keeps PPO at the expert; a reward that pays for something else (standing
still, moving the cart off centre) drives PPO away from it, however good the fit's other numbers look. The
budget is declared by the caller before the run; the pass rule is declared here: the expert-start run keeps
``>= STABILITY_THRESHOLD`` of the expert's level, measured as the normalized true return
``(R - R_random) / (R_expert - R_random)`` on the same evaluation episodes (a ratio of raw returns means
nothing where returns are negative, as on Pendulum).

Example:
    >>> STABILITY_THRESHOLD
    0.9
"""

from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Any

from reirl_torch.errors import UserError

__all__ = ["STABILITY_THRESHOLD", "expert_start_stability", "expert_actor"]

STABILITY_THRESHOLD = 0.9
"""The declared pass rule: the expert-start run keeps at least this share of the expert's normalized return."""


def expert_actor(env_name: str, expert_policy: str | os.PathLike | None = None) -> Any:
    """The expert's PPO actor: ``expert_policy`` (a :func:`reirl_torch.ppo.save_policy` file) or the shipped
    ``reirl_torch/data/<env>_expert.pt``; a missing file is an error naming it and the fix."""
    from reirl_torch import keys
    from reirl_torch.ppo import load_policy

    path = Path(expert_policy) if expert_policy is not None else (
        Path(__file__).resolve().parent / "data" / f"{env_name}_expert.pt")
    if not path.is_file():
        raise UserError(f"expert-start stability on {env_name!r} needs the expert's policy file; {path} does not exist "
                        "(give expert_policy=, a save_policy file, or ship reirl_torch/data/<env>_expert.pt).")
    return load_policy(path, log_prob_key=keys.PPO_LOG_PROB)[0]


def expert_start_stability(
    env_name: str,
    reward: Any,
    *,
    total_frames: int,
    seed: int = 0,
    eval_episodes: int = 10,
    expert_policy: str | os.PathLike | None = None,
    threshold: float = STABILITY_THRESHOLD,
    **ppo_kwargs: Any,
) -> dict[str, Any]:
    """PPO from the expert's policy under ``reward`` for ``total_frames`` frames, then the share of the expert's
    level it keeps.

    PPO runs through :func:`reirl_torch.ppo.recover_and_evaluate` with the env's
    :data:`~reirl_torch.ppo.RECOVERY_PRESETS` (``ppo_kwargs`` override them) and ``init_actor`` = the expert's
    actor (:func:`expert_actor`); the evaluator rolls out the final policy, the expert and the uniform policy on
    the same ``eval_episodes`` episodes.

    Args:
        env_name: a registered env with an expert policy file.
        reward: the reward PPO trains on (a :class:`~reirl_torch.features.LinearReward`, a control of
            :func:`reirl_torch.controls.control_reward`, any module with ``reward(step_td)``).
        total_frames: the declared PPO budget (frames).
        seed: PPO's and the evaluation's seed.
        eval_episodes: evaluation episodes (deterministic).
        expert_policy: the expert's policy file (default: the shipped one).
        threshold: the pass rule (default :data:`STABILITY_THRESHOLD`).

    Returns:
        ``{"env", "frames", "kept" (normalized return of the final policy), "return_ratio" (R / R_expert),
        "final_return", "expert_return", "random_return", "threshold", "passes"}``.

    Example:
        >>> from reirl_torch.controls import control_reward
        >>> out = expert_start_stability("cartpole", control_reward("true", "cartpole"), total_frames=256,
        ...                              frames_per_batch=256, lr=1e-7, eval_episodes=2)   # doctest: +SKIP
        >>> out["passes"]   # doctest: +SKIP
        True
    """
    from reirl_torch.ppo import RECOVERY_PRESETS, recover_and_evaluate

    if int(total_frames) < 1:
        raise UserError(f"expert_start_stability: total_frames (the declared budget) must be >= 1, got {total_frames}.")
    if int(eval_episodes) < 1:
        raise UserError(f"expert_start_stability: eval_episodes must be >= 1, got {eval_episodes}.")
    if not 0.0 < float(threshold) <= 1.0:
        raise UserError(f"expert_start_stability: threshold must be in (0, 1], got {threshold}.")
    actor = expert_actor(env_name, expert_policy)
    kw = {**RECOVERY_PRESETS.get(env_name, {}), **ppo_kwargs, "total_frames": int(total_frames)}
    num_envs = int(kw.pop("num_envs", 16))
    res = recover_and_evaluate(env_name, reward, seed=seed, num_envs=num_envs, init_actor=actor,
                               eval_episodes=int(eval_episodes), expert_policy=expert_policy, **kw)
    if res.expert_return is None:
        raise UserError(f"expert_start_stability: no expert return on {env_name!r} to compare with; give expert_policy=.")
    final, expert, rand = res.true_return["mean"], res.expert_return["mean"], res.random_return["mean"]
    kept = res.normalized_return
    return {
        "env": env_name, "frames": res.frames, "kept": kept, "return_ratio": final / expert if expert else float("nan"),
        "final_return": final, "expert_return": expert, "random_return": rand, "threshold": float(threshold),
        "passes": bool(math.isfinite(kept) and kept >= threshold),
    }
