"""The paper's experimental protocol on the tabular domains (section 5, 5.1, 5.2).

* :data:`PAPER_PROTOCOL`: number/length of demonstrations and evaluation trials per domain.
* :func:`expert_policy`: greedy optimal policy under the TRUE reward (value iteration).
* :func:`rollout_trajectories`: batched rollouts (one env per trajectory, no Python loop over
  trajectories) returned as :class:`reirl_torch.data.Trajectories`.
* :func:`expert_demonstrations`, :func:`uniform_samples`: the two data sets RE-IRL consumes.
* :func:`evaluate`, :func:`evaluate_reward`: the paper's metrics; a learned reward is evaluated by
  planning with the *accurate* transition model (section 5: "we will use the accurate transition
  functions for finding the optimal policies corresponding to the learned reward functions").

Example:
    >>> demos = expert_demonstrations("racetrack", num_demos=4, horizon=10)
    >>> demos.num_trajectories, demos.horizon
    (4, 10)
"""

from __future__ import annotations

from typing import Any

import torch
from tensordict import TensorDictBase
from torch import Tensor

from reirl_torch import keys
from reirl_torch.data import Trajectories
from reirl_torch.envs.model import TabularModel
from reirl_torch.envs.tabular import TabularEnv
from reirl_torch.planning import policy_evaluation, value_iteration
from reirl_torch.policies import TabularPolicy, UniformPolicy

__all__ = [
    "PAPER_PROTOCOL",
    "expert_policy",
    "rollout_trajectories",
    "expert_demonstrations",
    "uniform_samples",
    "evaluate",
    "evaluate_reward",
    "plan_reward",
    "expected_return",
    "greedy_policy",
    "resolve_model",
]

PAPER_PROTOCOL: dict[str, dict[str, int]] = {
    "racetrack": {"num_demos": 10, "demo_horizon": 40, "eval_horizon": 50, "eval_trials": 1000},
    "racetrack_long": {"num_demos": 10, "demo_horizon": 40, "eval_horizon": 50, "eval_trials": 1000},
    "gridworld": {"num_demos": 10, "demo_horizon": 100, "eval_horizon": 100, "eval_trials": 1000},
}
"""Section 5.1 / 5.2: 10 demonstrations of length 40 (racetrack) / 100 (gridworld); results averaged
over 10^3 trials of length 50 (racetrack) / 100 (gridworld). ``racetrack_long`` (the original track,
a stress case) uses the racetrack numbers."""


def resolve_model(env_name_or_model: Any) -> TabularModel:
    """A :class:`TabularModel` from a registry name, an env with ``.model``, or a model."""
    if isinstance(env_name_or_model, TabularModel):
        return env_name_or_model
    if isinstance(env_name_or_model, str):
        from reirl_torch.envs import make

        return make(env_name_or_model, batch_size=[1]).model
    model = getattr(env_name_or_model, "model", None)
    if isinstance(model, TabularModel):
        return model
    raise TypeError(
        f"expected an env name, an env with a .model TabularModel, or a TabularModel; got {type(env_name_or_model).__name__}"
    )


def _protocol(model: TabularModel, key: str, value: int | None) -> int:
    if value is not None:
        from reirl_torch.validation import check_int

        return check_int(value, key, minimum=1)
    if model.name not in PAPER_PROTOCOL:
        raise ValueError(
            f"{key}=None needs a model whose .name is one of {sorted(PAPER_PROTOCOL)} (got {model.name!r}); pass {key}"
        )
    return PAPER_PROTOCOL[model.name][key]


def expert_policy(model: TabularModel) -> TabularPolicy:
    """Greedy optimal policy under the TRUE reward (value iteration to 1e-8; cached on the model).

    Example:
        >>> from reirl_torch.envs import make_gridworld_model
        >>> expert_policy(make_gridworld_model(size=4)).deterministic
        True
    """
    if "expert_actions" not in model._cache:
        model._cache["expert_actions"] = value_iteration(model).policy
    return TabularPolicy(model._cache["expert_actions"], num_actions=model.num_actions)


def rollout_trajectories(
    env_or_model: Any,
    policy: Any,
    num_trajectories: int,
    horizon: int,
    *,
    seed: int,
    baseline: Any | None = None,
    as_tensordict: bool = False,
) -> Trajectories | TensorDictBase:
    """Roll out ``num_trajectories`` trajectories of ``horizon`` steps in one batched env.

    Writes per step :data:`keys.SAMPLING_LOG_PROB` (by the policy), :data:`keys.BASELINE_LOG_PROB`
    (``baseline.log_prob`` of the same action, when ``baseline`` is given) and an all-True
    :data:`keys.MASK`. The env is seeded with ``seed``; a policy with ``set_seed`` is reseeded with
    ``seed + 1`` (so the call is reproducible whatever the policy's previous use).

    Args:
        env_or_model: a :class:`TabularModel`, or an env with ``.model`` (a :class:`TabularEnv` of batch
            size ``[num_trajectories]`` is used as is, otherwise a new one is built on its model).
        policy: a TensorDict module reading ``keys.STATE`` and writing ``keys.ACTION`` and
            ``keys.SAMPLING_LOG_PROB`` (:class:`TabularPolicy`, :class:`UniformPolicy`).
        num_trajectories: N.
        horizon: T.
        seed: RNG seed.
        baseline: optional baseline policy U with ``log_prob(state, action)``.
        as_tensordict: return the raw ``[N, T]`` TensorDict instead of :class:`Trajectories`.

    Example:
        >>> from reirl_torch.envs import make_gridworld_model
        >>> m = make_gridworld_model(size=5)
        >>> tr = rollout_trajectories(m, UniformPolicy(4), 3, 7, seed=0, baseline=UniformPolicy(4))
        >>> tr.td["baseline_log_prob"].shape
        torch.Size([3, 7])
    """
    from reirl_torch.validation import check_int

    num_trajectories = check_int(num_trajectories, "num_trajectories", minimum=1,
                                 fix="there are no demonstrations/samples to roll out.")
    horizon = check_int(horizon, "horizon", minimum=1)
    if isinstance(env_or_model, TabularEnv) and tuple(env_or_model.batch_size) == (num_trajectories,) \
            and env_or_model.max_steps is None:
        env = env_or_model
        env.set_seed(seed)
    else:
        env = TabularEnv(resolve_model(env_or_model), batch_size=[num_trajectories], seed=seed)
    if hasattr(policy, "set_seed"):
        policy.set_seed(seed + 1)
    with torch.no_grad():
        td = env.rollout(horizon, policy, break_when_any_done=False, auto_reset=True)
    td.set(keys.MASK, torch.ones(num_trajectories, horizon, dtype=torch.bool))
    if baseline is not None:
        td.set(keys.BASELINE_LOG_PROB, baseline.log_prob(td.get(keys.STATE), td.get(keys.ACTION)).to(torch.float32))
    if as_tensordict:
        return td
    return Trajectories(td)


def expert_demonstrations(
    env_name_or_model: Any, num_demos: int | None = None, horizon: int | None = None, seed: int = 0
) -> Trajectories:
    """Demonstrations of the optimal policy (:func:`expert_policy`); protocol defaults when None.

    Example:
        >>> expert_demonstrations("racetrack").horizon
        40
    """
    model = resolve_model(env_name_or_model)
    n = _protocol(model, "num_demos", num_demos)
    h = _protocol(model, "demo_horizon", horizon)
    return rollout_trajectories(model, expert_policy(model), n, h, seed=seed)


def uniform_samples(model: Any, num: int, horizon: int | None = None, seed: int = 0) -> Trajectories:
    """``num`` trajectories of the uniform policy (pi = U, so log importance weights are 0).

    ``horizon`` defaults to the protocol's demonstration horizon. Use a ``seed`` different from the
    demonstrations' one to get independent start states.

    Example:
        >>> uniform_samples("gridworld", 5, horizon=8, seed=1).num_trajectories
        5
    """
    model = resolve_model(model)
    h = _protocol(model, "demo_horizon", horizon)
    u = UniformPolicy(model.num_actions)
    return rollout_trajectories(model, u, num, h, seed=seed, baseline=UniformPolicy(model.num_actions))


def _goal_events(model: TabularModel, td: TensorDictBase) -> Tensor | None:
    if model.goal_feature is not None:
        rows = model.feature_table[:, model.goal_feature] > 0
        return rows[td.get(("next", keys.FEATURE_INDEX))]
    if model.goal_states is not None:
        return model.goal_states[td.get(("next", keys.STATE))]
    return None


def evaluate(
    model: Any, policy: Any, *, num_trials: int | None = None, horizon: int | None = None, seed: int = 0
) -> dict[str, Any]:
    """The paper's metrics of ``policy`` over ``num_trials`` batched trials of ``horizon`` steps.

    Returns:
        dict with
        ``reward_per_step`` (mean true reward per step over all trials and steps),
        ``steps_to_goal`` (mean over trials of the number of steps until the first finish / goal
        event, counting that step; a trial that never reaches it in the horizon counts ``horizon``),
        ``goal_reached_fraction`` (fraction of trials with at least one goal event),
        ``offtrack_rate`` (fraction of steps that drove off the track; None when the model has no
        off-track feature, e.g. the gridworld),
        ``discounted_return`` (mean over trials of ``sum_t gamma^t r_t``),
        ``num_trials``, ``horizon``.

    Example:
        >>> from reirl_torch.envs import make_racetrack_model
        >>> m = make_racetrack_model()
        >>> ev = evaluate(m, expert_policy(m), num_trials=100)
        >>> ev["offtrack_rate"] < 0.1
        True
    """
    model = resolve_model(model)
    n = _protocol(model, "eval_trials", num_trials)
    h = _protocol(model, "eval_horizon", horizon)
    td = rollout_trajectories(model, policy, n, h, seed=seed, as_tensordict=True)
    reward = td.get(("next", keys.REWARD)).reshape(n, h).to(torch.float64)
    disc = model.gamma ** torch.arange(h, dtype=torch.float64)
    out: dict[str, Any] = {
        "reward_per_step": reward.mean().item(),
        "discounted_return": (reward * disc).sum(-1).mean().item(),
        "num_trials": n,
        "horizon": h,
    }
    goal = _goal_events(model, td)
    if goal is not None:
        goal = goal.reshape(n, h)
        reached = goal.any(-1)
        first = torch.where(reached, goal.to(torch.int8).argmax(-1) + 1, torch.tensor(h))
        out["steps_to_goal"] = first.to(torch.float64).mean().item()
        out["goal_reached_fraction"] = reached.to(torch.float64).mean().item()
    else:
        out["steps_to_goal"] = None
        out["goal_reached_fraction"] = None
    if model.offtrack_feature is not None:
        rows = model.feature_table[:, model.offtrack_feature] > 0
        out["offtrack_rate"] = rows[td.get(("next", keys.FEATURE_INDEX))].to(torch.float64).mean().item()
    else:
        out["offtrack_rate"] = None
    return out


def expected_return(model: Any, policy: Any) -> float:
    """Exact expected return ``J = d0 . V^pi`` of ``policy`` under the TRUE reward at the model's gamma.

    ``V^pi`` comes from :func:`reirl_torch.planning.policy_evaluation` (float64); ``policy`` is ``[S]``
    long actions, ``[S, A]`` probabilities, or a :class:`TabularPolicy` / :class:`UniformPolicy`.

    Example:
        >>> from reirl_torch.envs import make_gridworld_model
        >>> m = make_gridworld_model(size=5)
        >>> expected_return(m, expert_policy(m)) > expected_return(m, UniformPolicy(4))
        True
    """
    model = resolve_model(model)
    S, A = model.num_states, model.num_actions
    if isinstance(policy, UniformPolicy):
        table = torch.full((S, A), 1.0 / A, dtype=torch.float64)
    elif isinstance(policy, TabularPolicy):
        table = policy.actions if policy.deterministic else policy.probs
    else:
        table = torch.as_tensor(policy)
    v = policy_evaluation(model, table)
    return float(model.initial.to(torch.float64) @ v)


def plan_reward(model: Any, theta: Tensor) -> Tensor:
    """``[S]`` greedy actions of value iteration with the model's dynamics under the linear reward
    ``model.feature_table @ theta`` (section 5: learned rewards are planned with the accurate model).

    ``theta`` is rescaled by ``max |theta|`` first (the greedy policy is invariant to a positive rescale;
    it keeps the absolute VI tolerance meaningful when an unregularised dual drove ``|theta|`` large).

    Example:
        >>> from reirl_torch.envs import make_gridworld_model
        >>> m = make_gridworld_model(size=4)
        >>> bool((plan_reward(m, m.true_theta) == expert_policy(m).actions).all())
        True
    """
    model = resolve_model(model)
    theta = torch.as_tensor(theta).detach().to(torch.float64).reshape(-1)
    if theta.shape != (model.num_features,):
        raise ValueError(f"theta must have shape ({model.num_features},) = model.num_features, got {tuple(theta.shape)}")
    scale = theta.abs().max()
    theta_plan = theta / scale if scale > 0 and torch.isfinite(scale) else theta
    return value_iteration(model, model.expected_reward(theta_plan)).policy


def greedy_policy(model: Any, theta: Tensor, feature_map: Any = None) -> TabularPolicy:
    """Greedy optimal policy of the TRUE dynamics under the learned reward ``theta . f`` (section 5).

    With ``feature_map=None`` the reward is the model's own features (:func:`plan_reward`); any other
    feature map is tabulated over every transition outcome (``rewards.outcome_reward_table``) and divided
    by its largest absolute value (the greedy policy is invariant to a positive rescale).

    Example:
        >>> from reirl_torch.envs import make_gridworld_model
        >>> m = make_gridworld_model(size=4)
        >>> bool((greedy_policy(m, m.true_theta).actions == expert_policy(m).actions).all())
        True
    """
    model = resolve_model(model)
    if feature_map is None:
        return TabularPolicy(plan_reward(model, theta), num_actions=model.num_actions)
    from reirl_torch.rewards import outcome_reward_table

    reward = outcome_reward_table(model, feature_map, torch.as_tensor(theta).detach())
    scale = reward.abs().max()
    if scale > 0 and torch.isfinite(scale):
        reward = reward / scale
    return TabularPolicy(value_iteration(model, reward).policy, num_actions=model.num_actions)


def evaluate_reward(model: Any, theta: Tensor, feature_map: Any = None, **kw: Any) -> dict[str, Any]:
    """The one evaluation of a learned reward: plan with the TRUE model under ``theta . f``
    (:func:`greedy_policy`), :func:`evaluate` the greedy policy under the TRUE reward, and report its
    exact ``expected_return`` (:func:`expected_return`).

    ``feature_map=None`` uses the model's own reward features (the reproductions); any ``FeatureMap``
    works (``reirl evaluate`` of a checkpoint). ``kw`` goes to :func:`evaluate` (num_trials, horizon, seed).

    Example:
        >>> from reirl_torch.envs import make_racetrack_model
        >>> m = make_racetrack_model()
        >>> evaluate_reward(m, m.true_theta, num_trials=50)["reward_per_step"] > 0
        True
    """
    model = resolve_model(model)
    theta = torch.as_tensor(theta).detach()
    if feature_map is None:
        theta = theta.to(torch.float64).reshape(-1)
    policy = greedy_policy(model, theta, feature_map)
    out = evaluate(model, policy, **kw)
    out["expected_return"] = expected_return(model, policy.actions)
    flat = theta.to(torch.float64).reshape(-1)
    out["theta"] = flat.tolist() if flat.numel() <= 16 else None
    return out
