"""What a policy recovery returns: :class:`RecoveryResult` (the recovered actor, its true return beside the
expert's and random's, and on an env with an exact model the greedy action table scored by the paper's
protocol), and :func:`normalized_return`.

Example:
    >>> normalized_return(5.0, expert=10.0, random=0.0)
    0.5
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import torch

from reirl_torch.ppo.networks import PolicyConfig

__all__ = ["RecoveryResult", "normalized_return"]


@dataclass(repr=False)
class RecoveryResult:
    """Outcome of :func:`recover_and_evaluate` (and of :func:`recover_policy` / :func:`recover_from_checkpoint`).

    Attributes:
        actor: the trained stochastic PPO actor (``ProbabilisticActor``).
        policy: with an exact model (:class:`ExactModelEvaluator`): the greedy policy as a
            :class:`~reirl_torch.policies.TabularPolicy` (or the ``[S]`` tensor without the protocol);
            otherwise the actor.
        action_table: ``[S]`` greedy actions (exact model; None otherwise).
        ppo_true_reward_per_step, planner_true_reward_per_step, ratio: paper-protocol figures of the greedy
            PPO policy and of the exact planner under the same theta (exact model; NaN otherwise).
        ppo_eval, planner_eval: the protocol's full records (exact model).
        frames, wall_time_s, cpu_time_s, history: from :class:`PPOResult`.
        true_return, expert_return, random_return: :func:`evaluate_policy` records (mean, std, returns)
            of the recovered policy, the expert and the uniform policy on the same evaluation episodes.
        normalized_return: ``(R - R_random) / (R_expert - R_random)`` of the mean true returns.
        config: the actor's :class:`PolicyConfig`.
    """

    actor: Any
    policy: Any
    action_table: torch.Tensor | None
    ppo_true_reward_per_step: float = float("nan")
    planner_true_reward_per_step: float = float("nan")
    ratio: float = float("nan")
    ppo_eval: Any = None
    planner_eval: Any = None
    frames: int = 0
    wall_time_s: float = 0.0
    cpu_time_s: float = 0.0
    history: list[dict] = field(default_factory=list)
    true_return: dict | None = None
    expert_return: dict | None = None
    random_return: dict | None = None
    normalized_return: float = float("nan")
    config: PolicyConfig | None = None

    def summary(self) -> dict[str, Any]:
        """The headline figures as a flat dict (what ``reirl recover`` prints and saves)."""
        out: dict[str, Any] = {}
        if self.action_table is not None:
            out.update(ppo_true_reward_per_step=self.ppo_true_reward_per_step,
                       planner_true_reward_per_step=self.planner_true_reward_per_step, ratio=self.ratio)
        for name, rec in (("ppo", self.true_return), ("expert", self.expert_return), ("random", self.random_return)):
            if rec is not None:
                out[f"{name}_return_mean"] = rec["mean"]
                out[f"{name}_return_std"] = rec["std"]
        if self.true_return is not None:  # None (JSON null) without an expert to normalize by
            out["normalized_return"] = self.normalized_return if math.isfinite(self.normalized_return) else None
            out["eval_episodes"] = self.true_return["num_episodes"]
        out.update(frames=self.frames, wall_time_s=round(self.wall_time_s, 2), cpu_time_s=round(self.cpu_time_s, 2))
        if isinstance(self.ppo_eval, dict):
            for k in ("steps_to_goal", "goal_reached_fraction", "offtrack_rate"):
                out[f"ppo_{k}"] = self.ppo_eval.get(k)
        return out

    def report(self) -> str:
        """Human-readable lines: true return mean +- std next to the expert's and random's."""
        lines = []
        if self.true_return is not None:
            n = self.true_return["num_episodes"]
            lines.append(f"true return over {n} evaluation episodes (mean +- std):")
            for name, rec in (("recovered (PPO)", self.true_return), ("expert", self.expert_return),
                              ("random", self.random_return)):
                if rec is not None:
                    source = f"   ({rec['source']})" if rec.get("source") else ""
                    lines.append(f"  {name:>16}: {rec['mean']:10.3f} +- {rec['std']:.3f}{source}")
            if math.isfinite(self.normalized_return):
                lines.append(f"  {'normalized':>16}: {self.normalized_return:10.3f}   (0 = random, 1 = expert)")
            elif self.expert_return is None:
                env = getattr(self.config, "env", None) or "<env>"
                lines.append(f"  {'normalized':>16}: not computed: no expert return for env {env!r} to compare with "
                             "(give reirl recover --expert-return R, the expert's mean return, or fit from "
                             "demonstrations that carry the env's reward: an .npz with rews, a file with "
                             "('next', 'reward'))")
            else:
                lines.append(f"  {'normalized':>16}: not computed: the expert's and random's returns are equal")
        if self.action_table is not None and math.isfinite(self.ratio):
            lines.append(f"paper protocol: PPO {self.ppo_true_reward_per_step:.4f} / planner "
                         f"{self.planner_true_reward_per_step:.4f} true reward per step = {self.ratio:.3f}")
        lines.append(f"PPO frames {self.frames}, wall {self.wall_time_s:.1f} s")
        return "\n".join(lines)

    def __repr__(self) -> str:
        body = ", ".join(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}" for k, v in self.summary().items())
        return f"RecoveryResult({body})"


def normalized_return(r: float, expert: float, random: float) -> float:
    """``(r - random) / (expert - random)`` (NaN when expert == random)."""
    return (r - random) / (expert - random) if expert != random else float("nan")
