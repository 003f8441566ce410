"""Per-trajectory outcomes (catch, clean catch, rim distance) and the shaped ("true") catch objective."""

from __future__ import annotations

import torch
from tensordict import TensorDict, TensorDictBase

from reirl_torch import keys
from reirl_torch.envs.ball_in_cup.model import CONTACT, CUP_DEPTH, SUCCESS_STEPS, in_cup

__all__ = ["trajectory_outcome", "shaped_objective"]


def trajectory_outcome(td: TensorDictBase) -> TensorDict:
    """Per-trajectory outcome of a ``[B, T]`` rollout.

    Returns a ``[B]`` tensordict with ``caught`` (in the cup on each of the last :data:`SUCCESS_STEPS`
    steps: the paper's proxy success), ``clean`` (caught with no ball-cup contact before the ball first
    entered the cup), ``entry_step`` (first in-cup step, T if never), ``rim_distance`` (horizontal
    ball-rim-centre distance at the first downward crossing of the rim plane, linearly interpolated;
    1.0 if never), ``max_height`` (highest ball height relative to the rim) and ``contact_before_entry``.
    """
    obs = td[keys.NEXT, keys.OBSERVATION].to(torch.float64)
    B, T = obs.shape[:2]
    inside = in_cup(obs)  # [B, T]
    caught = inside[:, -SUCCESS_STEPS:].all(-1)
    steps = torch.arange(T).expand(B, T)
    entry = torch.where(inside, steps, torch.full_like(steps, T)).min(-1).values
    contact = td[keys.NEXT, CONTACT].squeeze(-1)
    before = steps < entry.unsqueeze(-1)
    contact_before = (contact & before).any(-1)
    r = obs[..., 6:9] - obs[..., 0:3]
    h = r[..., 2] - CUP_DEPTH  # height above the rim plane
    # first downward crossing of the rim plane: h[t-1] > 0 >= h[t]
    cross = (h[:, :-1] > 0) & (h[:, 1:] <= 0)
    has = cross.any(-1)
    tc = torch.where(cross, steps[:, 1:], torch.full_like(steps[:, 1:], T)).min(-1).values.clamp(max=T - 1)
    idx = tc.unsqueeze(-1)
    h1, h0 = h.gather(1, idx).squeeze(-1), h.gather(1, (idx - 1).clamp(min=0)).squeeze(-1)
    frac = (h0 / (h0 - h1).clamp(min=1e-9)).clamp(0, 1)
    rxy = r[..., :2]
    p1 = rxy.gather(1, idx.unsqueeze(-1).expand(B, 1, 2)).squeeze(1)
    p0 = rxy.gather(1, (idx - 1).clamp(min=0).unsqueeze(-1).expand(B, 1, 2)).squeeze(1)
    pc = p0 + frac.unsqueeze(-1) * (p1 - p0)
    rim_d = torch.where(has, torch.linalg.vector_norm(pc, dim=-1), torch.ones(B, dtype=torch.float64))
    return TensorDict(
        {
            "caught": caught,
            "clean": caught & ~contact_before,
            "entry_step": entry,
            "rim_distance": rim_d,
            "max_height": h.max(-1).values,
            "contact_before_entry": contact_before,
            "in_cup_fraction": inside.to(torch.float64).mean(-1),
            "max_excursion": torch.linalg.vector_norm(obs[..., 0:3], dim=-1).max(-1).values,
        },
        batch_size=[B],
    )


def shaped_objective(td: TensorDictBase, outcome: TensorDict | None = None) -> torch.Tensor:
    """The "true" shaped catch objective used to synthesize demonstrations (higher is better), ``[B]``.

    ``J = 2 * in_cup_fraction + exp(-100 d^2) + min(max_height, 0) - 1.0 * contact_before_entry
    - 1e-4 * mean |a|^2``, with d the horizontal ball-rim distance at the first downward rim crossing
    (Kober-style), max_height the ball's highest point above the rim plane (swing-up shaping) and the
    contact penalty against rim/outside "bounce catches" (docs/ball_in_cup.md). There is no penalty on
    the cup's excursion (``max_excursion`` is reported only): the synthesized catches move the cup
    0.7-2.8 m (docs/ball_in_cup.md, deviations).
    """
    o = trajectory_outcome(td) if outcome is None else outcome
    a = td[keys.ACTION].to(torch.float64)
    effort = (a * a).sum(-1).mean(-1)
    return (
        2.0 * o["in_cup_fraction"]
        + torch.exp(-100.0 * o["rim_distance"] ** 2)
        + o["max_height"].clamp(max=0.0)
        - 1.0 * o["contact_before_entry"].to(torch.float64)
        - 1e-4 * effort
    )
