"""What an env supplies to the data adapter: its sampler (uniform policy, expert, collection) and its weights.

:class:`reirl_torch.lightning.REIRLDataModule` is one path for every env. It asks the env's sampler, chosen
once from the env (:func:`sampler_for`), for what differs between envs, and it never looks at the kind of env:

* :class:`EnvSampler`, any TorchRL env: pi and U uniform over the action spec, the expert a registered one,
  whole episodes collected (padded and masked), and the importance weights tracked per trajectory and
  round (:class:`TrajectoryWeights`: ``ln U(tau) - ln sum_m (N_m / N) pi_m(tau)`` from the recorded per-step
  log-probabilities; adaptive rounds train a policy, :func:`reirl_torch.adaptive.model_free_round`).
* :class:`ExactModelSampler`, an env that exposes its exact model (``env.model``, a
  :class:`~reirl_torch.envs.model.TabularModel`): pi and U uniform over the model's actions, the exact
  expert (value iteration on the true reward), fixed-horizon trajectories. When the recipe keeps the paper's
  setting (no sampling policy, baseline or samples file), its weights are the model's
  (:class:`ModelWeights`): every round's ln pi_m(a|s) table, the mixture weights over the tables, and
  adaptive rounds that sample the exact P(tau | theta) policy (:func:`reirl_torch.adaptive.exact_model_round`).
  Otherwise it weighs per trajectory, as every other env.

Example:
    >>> from reirl_torch.envs import make_gridworld_model
    >>> sampler = sampler_for(make_gridworld_model(size=5), probe_env=None)
    >>> type(sampler).__name__, sampler.uniform_policy().num_actions
    ('ExactModelSampler', 4)
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import torch

from reirl_torch import keys
from reirl_torch.data import Trajectories

__all__ = ["EnvSampler", "ExactModelSampler", "TrajectoryWeights", "ModelWeights", "sampler_for"]


class TrajectoryWeights:
    """The general weights: every trajectory's ln pi_m under every round's policy and its ln U (``dm.add_round``)."""

    always_weighted = True
    """The batch always carries ``keys.LOG_WEIGHTS`` (pi and U may differ in round 0)."""

    def first_round(self, dm: Any, seed: int) -> None:
        """The first round: the samples file, or ``dm.num_samples`` trajectories under the sampling policy."""
        if dm.samples_path:
            from reirl_torch.resources import resolve_path

            traj = dm.check_loaded(Trajectories.load(resolve_path(dm.samples_path, "samples_path")),
                                   f"samples_path {dm.samples_path}")
            if keys.SAMPLING_LOG_PROB not in traj.td.keys():
                raise ValueError(
                    f"samples file {dm.samples_path} has no {keys.SAMPLING_LOG_PROB!r}: importance weights need "
                    "ln pi(a_t|s_t) of every recorded action."
                )
            dm.add_round(dm.sampling_policy() if dm.sampling_policy_spec is not None else None, traj=traj)
        else:
            dm.add_round(dm.sampling_policy(), dm.num_samples, seed=seed + 1)

    def adaptive_round(self, module: Any, dm: Any) -> Any:
        """A trained policy for the current reward (:func:`reirl_torch.adaptive.model_free_round`)."""
        from reirl_torch.adaptive import model_free_round

        return model_free_round(module, dm)

    def log_weights(self, dm: Any) -> torch.Tensor:
        """``[N]`` ln U(tau) - ln sum_m (N_m/N) pi_m(tau) (:func:`reirl_torch.adaptive.mixture_of_rounds`)."""
        from reirl_torch.adaptive import mixture_of_rounds

        return mixture_of_rounds(dm.baseline_log_probs, dm.round_log_probs, dm.round_sizes())

    def state_dict(self, dm: Any) -> dict:
        """The ``[M, N]`` ln pi_m(tau_j) table, ln U(tau_j) and every later round policy's plain state."""
        if dm.round_log_probs is None:
            return {}
        return {"round_log_probs": dm.round_log_probs.clone(), "baseline_log_probs": dm.baseline_log_probs.clone(),
                "round_states": dm.round_states[1:]}

    def load_state_dict(self, dm: Any, state: dict) -> None:
        if "round_log_probs" in state:
            from reirl_torch.adaptive import rebuild_round_policy

            dm.round_log_probs = state["round_log_probs"]
            dm.baseline_log_probs = state["baseline_log_probs"]
            for st in state.get("round_states", []):
                dm.round_policies.append(rebuild_round_policy(dm, st))
                dm.round_states.append(st)


class ModelWeights:
    """The paper's setting on an env with an exact model: pi = U = uniform in round 0 (weights exactly 1), and
    each later round's ln pi_m(a|s) table kept (``dm.sampling_log_tables``) for the mixture weights."""

    always_weighted = False
    """Round 0 alone needs no weights (pi = U), so the batch carries ``keys.LOG_WEIGHTS`` only after a round."""

    def __init__(self, model: Any) -> None:
        self.model = model

    def uniform_log_table(self) -> torch.Tensor:
        """``[S, A]`` ln U(a|s) = -ln A."""
        A = self.model.num_actions
        return torch.full((self.model.num_states, A), -math.log(A))

    def first_round(self, dm: Any, seed: int) -> None:
        """``dm.num_samples`` trajectories of the uniform policy, with its log table."""
        from reirl_torch.policies import UniformPolicy

        dm.add_samples(UniformPolicy(self.model.num_actions), self.uniform_log_table(), dm.num_samples, seed=seed + 1)

    def adaptive_round(self, module: Any, dm: Any) -> Any:
        """The exact P(tau | theta) policy of the model (:func:`reirl_torch.adaptive.exact_model_round`)."""
        from reirl_torch.adaptive import exact_model_round

        return exact_model_round(module, dm)

    def log_weights(self, dm: Any) -> torch.Tensor:
        """``[N]`` mixture weights over the rounds' tables (:func:`reirl_torch.adaptive.mixture_log_weights`)."""
        from reirl_torch.adaptive import mixture_log_weights

        td = Trajectories.cat(dm.sampled).td
        return mixture_log_weights(
            td.get(keys.STATE), td.get(keys.ACTION), td.get(keys.STEP_COUNT), td.get(keys.MASK),
            dm.sampling_log_tables, [len(t) for t in dm.sampled], self.uniform_log_table(),
        )

    def state_dict(self, dm: Any) -> dict:
        return {}  # the tables are the "log_tables" every DataModule state carries

    def load_state_dict(self, dm: Any, state: dict) -> None:
        return None


class EnvSampler:
    """The sampler of any TorchRL env (no exact model): see the module docstring.

    Args:
        env: the env's registered name (for messages).
        probe_env: builds (once) a batch-[1] env, for its action spec.
    """

    model: Any = None
    """The env's exact model (None: the env has none)."""

    def __init__(self, env: str = "", probe_env: Callable[[], Any] | None = None) -> None:
        self.env = env
        self.probe_env = probe_env

    def uniform_policy(self, role: str = "sampling_policy") -> Any:
        """pi (``role="sampling_policy"``) or U (``role="baseline"``) uniform over the action spec; U needs a
        bounded spec (the error names the env)."""
        from reirl_torch.policies import UniformActionPolicy

        env = self.probe_env()
        try:
            return UniformActionPolicy(env.action_spec, batch_dims=len(env.batch_size))
        except ValueError as e:
            if role == "baseline":
                raise ValueError(f"env {self.env!r}: {e}") from e
            raise

    def expert_demonstrations(self, num: int, horizon: int, seed: int) -> Trajectories | None:
        """The env's exact expert's demonstrations (None: the env has no exact expert)."""
        return None

    def collect(self, env_fn: Callable[[], Any], policy: Any, num: int, horizon: int, *, baseline: Any, seed: int,
                num_workers: int = 1) -> Trajectories:
        """``num`` whole episodes of at most ``horizon`` steps (padded and masked), in one process."""
        from reirl_torch.collection import collect_episodes

        if num_workers > 1:
            raise ValueError(f"num_workers={num_workers}: episode collection on {self.env!r} runs in one process; set num_workers=1.")
        return collect_episodes(env_fn, policy, num, horizon, baseline=baseline, seed=seed)

    def weights(self, sampling_policy: Any, baseline: Any, samples_path: str | None) -> TrajectoryWeights | ModelWeights:
        """The weights of a recipe with these ``data.sampling_policy`` / ``data.baseline`` / ``data.samples_path``."""
        return TrajectoryWeights()


class ExactModelSampler(EnvSampler):
    """The sampler of an env with an exact model (``env.model``): see the module docstring.

    Args:
        model: the env's exact model.
        env, probe_env: as :class:`EnvSampler`.
    """

    def __init__(self, model: Any, env: str = "", probe_env: Callable[[], Any] | None = None) -> None:
        super().__init__(env, probe_env)
        self.model = model

    def uniform_policy(self, role: str = "sampling_policy") -> Any:
        """Uniform over the model's actions."""
        from reirl_torch.policies import UniformPolicy

        return UniformPolicy(self.model.num_actions)

    def expert_demonstrations(self, num: int, horizon: int, seed: int) -> Trajectories:
        """Demonstrations of the optimal policy of the true reward (:func:`reirl_torch.protocol.expert_demonstrations`)."""
        from reirl_torch.protocol import expert_demonstrations

        return expert_demonstrations(self.model, num_demos=num, horizon=horizon, seed=seed)

    def collect(self, env_fn: Callable[[], Any], policy: Any, num: int, horizon: int, *, baseline: Any, seed: int,
                num_workers: int = 1) -> Trajectories:
        """``num`` trajectories of exactly ``horizon`` steps (the model never terminates early)."""
        from reirl_torch.collection import collect_trajectories

        return collect_trajectories(env_fn, policy, num, horizon, baseline=baseline, seed=seed, num_workers=num_workers)

    def weights(self, sampling_policy: Any, baseline: Any, samples_path: str | None) -> TrajectoryWeights | ModelWeights:
        """The model's weights in the paper's setting (all three None), else the general ones."""
        if sampling_policy is None and baseline is None and samples_path is None:
            return ModelWeights(self.model)
        return TrajectoryWeights()


def sampler_for(model: Any, env: str = "", probe_env: Callable[[], Any] | None = None) -> EnvSampler:
    """The sampler of an env whose exact model is ``model`` (``env.model``; None for an env without one)."""
    return EnvSampler(env, probe_env) if model is None else ExactModelSampler(model, env, probe_env)
