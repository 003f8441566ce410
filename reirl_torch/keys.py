"""The one place where tensordict key names live.

TorchRL's default key names have changed between releases (``sample_log_prob`` vs
``action_log_prob``), so reirl_torch pins its own. Every module reads keys from here.

Example:
    >>> from reirl_torch import keys
    >>> keys.SAMPLING_LOG_PROB
    'sampling_log_prob'
"""

from __future__ import annotations

OBSERVATION = "observation"
"""Structured float observation ``[..., d]`` (positions, velocities) for neural policies."""
STATE = "state"
"""Integer state index ``[...]`` on tabular envs."""
ACTION = "action"
"""Action: integer index ``[...]`` on tabular envs, float vector ``[..., a]`` on continuous ones."""
STEP_COUNT = "step_count"
"""Time index t of a step, 0 at the first step of a trajectory (read by time-localized features)."""
SAMPLING_LOG_PROB = "sampling_log_prob"
"""ln pi(a_t | s_t) of the action actually taken, under the policy that sampled it."""
BASELINE_LOG_PROB = "baseline_log_prob"
"""ln U(a_t | s_t) of the same action under the baseline policy U of Eq. (2)."""
MASK = "mask"
"""Bool ``[..., T]``: True on the real steps of a (padded) trajectory."""
ABSORBING = "absorbing"
"""Bool ``[..., T]``: True on the steps after an episode ended, where it sits in the absorbing state
(``Trajectories.to_absorbing``); those steps are real (``MASK`` True) but take no action."""
EPISODE_STEP = "episode_step"
"""Time index of a step in its whole episode, kept by ``Trajectories.segments`` (whose ``STEP_COUNT`` restarts
at 0 in every segment)."""
COMPONENT_LOG_PROBS = "component_log_probs"
"""``[..., T, M]`` ln pi_m(a_t | s_t) of the recorded action under each of the M sampling policies of a mixture."""
FEATURE_INDEX = "feature_index"
"""Written by tabular envs under ``("next", FEATURE_INDEX)``: row of ``model.feature_table`` for the step."""
FEATURES = "features"
"""Per-step reward features ``[..., k]``."""
REWARD = "reward"
DONE = "done"
TERMINATED = "terminated"
TRUNCATED = "truncated"
NEXT = "next"
LEARNED_REWARD = "learned_reward"
"""theta . f written by :class:`reirl_torch.features.LinearReward`."""

# groups inside the TensorDict consumed by REIRLLoss
EXPERT = "expert"
SAMPLED = "sampled"

# precomputed inputs of REIRLLoss (used instead of trajectories when the feature map is fixed)
EXPERT_COUNTS = "expert_counts"
SAMPLE_COUNTS = "sample_counts"
LOG_WEIGHTS = "log_weights"

# PPO policy recovery (reirl_torch.ppo)
TRUE_REWARD = "true_reward"
"""The env's own (true) reward, kept under ``("next", TRUE_REWARD)`` when a learned reward replaces it."""
PPO_LOG_PROB = "ppo_log_prob"
"""ln pi(a_t | s_t) written by the PPO actor and read by ClipPPOLoss (pinned: TorchRL's default changed)."""
STATE_VALUE = "state_value"
"""Critic output V(s) of the PPO value network."""
ADVANTAGE = "advantage"
"""GAE advantage written for ClipPPOLoss."""
VALUE_TARGET = "value_target"
"""GAE value target written for ClipPPOLoss's critic."""
