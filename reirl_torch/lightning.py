"""Lightning adapter: ``REIRLDataModule`` and ``REIRLModule`` (the only module that imports Lightning).

One pipeline for any TorchRL env (discrete or continuous actions): demonstrations (a file or a
registered expert) and trajectories sampled under a policy pi (any TensorDict module recording
``keys.SAMPLING_LOG_PROB``) -> importance weights ``ln w(tau) = sum_t ln U(a_t|s_t) - ln pi(a_t|s_t)``
against a baseline U (default: the uniform density over a bounded action spec) -> ``REIRLLoss`` ->
Lightning fit of theta (and of a neural feature map) -> checkpoint. The tabular envs of the paper are one
instance (their exact expert and uniform sampling, unchanged).

``__init__`` signatures are the config (LightningCLI); every argument is a plain value, so
``save_hyperparameters()`` stores a checkpoint that ``REIRLModule.load_from_checkpoint(path)`` rebuilds
with no other code and loads with ``weights_only=True``.

Example:
    >>> import lightning.pytorch as L
    >>> dm = REIRLDataModule(env="gridworld", env_kwargs={"size": 5}, num_demos=4, num_samples=16,
    ...                      demo_horizon=10, sample_horizon=10, num_envs=8)
    >>> module = REIRLModule(env="gridworld", env_kwargs={"size": 5}, l2=1.0)
    >>> trainer = L.Trainer(max_epochs=2, logger=False, enable_checkpointing=False,
    ...                     enable_progress_bar=False, enable_model_summary=False)
    >>> trainer.fit(module, datamodule=dm)
    >>> module.theta.shape
    torch.Size([3])
"""

from __future__ import annotations

import functools
import inspect
import math
import os
import warnings
from pathlib import Path
from typing import Any

import lightning.pytorch as L
import torch
from lightning.fabric.plugins.io.torch_io import TorchCheckpointIO
from tensordict import TensorDict
from torch.utils.data import DataLoader

from reirl_torch import keys
from reirl_torch.data import Trajectories
from reirl_torch import envs as _envs
from reirl_torch.envs import make as make_env
from reirl_torch.features import LinearReward, MLPFeatures
from reirl_torch.features.factory import DEFAULT_TRUSTED_MODULES, build_feature_map, check_trusted, feature_class_paths
from reirl_torch.fit import DEFAULT_L2, ZERO_THETA_WARNING, warn_if_untrusted
from reirl_torch.objectives import REIRLLoss, hoeffding_epsilon, optimality_residual, theta_zero_is_optimal
from reirl_torch.objectives.diagnostics import RESIDUAL_TOL, FitDiagnostics, fit_diagnostics
from reirl_torch.objectives.distributed import global_mean, shard_bounds, shard_seed, shards_of_rank, world
from reirl_torch import validation
from reirl_torch.resources import resolve_path

__all__ = ["REIRLDataModule", "REIRLModule", "UnboundedDualError", "load_reirl_checkpoint", "fit_reward", "AtomicCheckpointIO"]

ESS_WARN_FRACTION = 0.05
"""A fit whose effective sample size falls below this fraction of N is reported (warning + ``low_ess``)."""


MODULE_RESIDUAL_TOL = 10 * RESIDUAL_TOL
"""``REIRLModule``'s default ``residual_tol`` (1e-5): its theta is a float32 parameter, whose rounding alone
leaves a relative Eq. (7) residual of ~1e-6 when |theta| is ~50 (measured on the gridworld MLP recipe);
:func:`reirl_torch.fit.fit_reirl` works in float64 and uses 1e-6."""


class UnboundedDualError(ValueError):
    """The RE-IRL dual is unbounded on these samples: theta runs off to infinity (-g(theta) -> -inf)."""


def _is_plain(value: Any) -> bool:
    """Whether a constructor argument is a plain (checkpoint-safe) value."""
    return value is None or isinstance(value, (str, int, float, bool, dict, list, tuple))

# Lightning 2.6's own utilities/_pytree.py constructs torch's deprecated ``LeafSpec()`` for every dataloader
# it flattens (Lightning-AI/pytorch-lightning#21326), so each fit warned. Nothing of ours is deprecated; this
# one message, raised from that one Lightning module, is silenced (the filter matches both).
warnings.filterwarnings(
    "ignore", message=r"`isinstance\(treespec, LeafSpec\)` is deprecated", category=FutureWarning,
    module=r"lightning\.pytorch\.utilities\._pytree",
)


def _global_seed(seed: int | None) -> int:
    """Seeds live in one place: ``seed_everything`` (``PL_GLOBAL_SEED``) unless given explicitly."""
    if seed is not None:
        return int(seed)
    return int(os.environ.get("PL_GLOBAL_SEED", 0))


@functools.lru_cache(maxsize=8)
def _env_model_cached(env: str, frozen_kwargs: tuple) -> Any:
    if env.startswith(_envs.GYM_PREFIX):
        return None
    from reirl_torch.envs import TabularEnv, _resolve

    factory = _resolve(env)[0]
    if isinstance(factory, type) and not issubclass(factory, TabularEnv):
        return None  # e.g. ball_in_cup (a MujocoEnv): no tabular model, and nothing is built
    return getattr(make_env(env, batch_size=[1], **dict(frozen_kwargs)), "model", None)


def env_model(env: str, env_kwargs: dict | None = None) -> Any:
    """The exact ``TabularModel`` of a registered env (None for envs without one)."""
    try:
        frozen = tuple(sorted((env_kwargs or {}).items()))
        hash(frozen)
    except TypeError:  # unhashable kwargs (lists): no cache
        if env.startswith(_envs.GYM_PREFIX):
            return None
        return getattr(make_env(env, batch_size=[1], **dict(env_kwargs or {})), "model", None)
    return _env_model_cached(env, frozen)


def _subsample_demos(demos: Trajectories, num_demos: int | None, seed: int, path: str) -> Trajectories:
    """``num_demos`` of the file's demonstrations, drawn without replacement by ``seed`` (None: all of them)."""
    if num_demos is None or num_demos == len(demos):
        return demos
    if num_demos > len(demos):
        raise ValueError(f"num_demos={num_demos} but demos_path {path} holds {len(demos)} demonstrations; give "
                         f"num_demos <= {len(demos)}, or leave num_demos out to use all {len(demos)}.")
    idx = torch.randperm(len(demos), generator=torch.Generator().manual_seed(int(seed)))[:num_demos]
    return demos[idx.sort().values]


class REIRLDataModule(L.LightningDataModule):
    """Expert demonstrations and trajectories sampled under a policy pi, as one full batch, on any env.

    The collector runs in ``setup`` (outside the DataLoader); every epoch yields the same batch
    ``TensorDict(expert=[M, T], sampled=[N, T], log_weights=[N])``.

    * **Demonstrations**: ``demos_path`` (a ``Trajectories.save`` file or a tensordict memmap folder), else
      the env's exact expert (tabular envs: value iteration on the true reward), else the expert policy
      registered with ``reirl_torch.envs.register(..., expert=...)``.
    * **Samples**: ``num_samples`` trajectories collected under the sampling policy pi (default: uniform
      over the action spec), or read from ``samples_path`` (they must hold ``keys.SAMPLING_LOG_PROB``). On
      envs that terminate early the trajectories are whole episodes of at most ``sample_horizon`` steps,
      padded and masked.
    * **Baseline U** of Eq. (2): ``None``/``"uniform"``: the uniform density over a bounded action spec
      (discrete: ``ln U = -ln A``; a box: ``-sum_i ln(high_i - low_i)``; unbounded actions raise and ask for
      U); ``"sampling"``: U = the first round's pi, so that round 0's weights are exactly 1 (the learned
      reward then reweights trajectories relative to pi); or a module with ``log_prob(observation,
      action)`` / ``log_prob_td(td)``.
    * **Weights** ``ln w(tau) = ln U(tau) - ln sum_m (N_m / N) pi_m(tau)`` from the per-step log-probs the
      collector recorded (one round: ``sum_t ln U - ln pi``).

    With ``resample_every > 0`` (adaptive sampling, beyond the paper) :class:`REIRLModule` adds rounds of
    trajectories from a policy for its current reward: on tabular envs the policy with the action
    conditionals of P(tau | theta) (``reirl_torch.adaptive``); elsewhere PPO on the current reward
    (``reirl_torch.adaptive.model_free_round``). Every round is kept and weighted as a mixture; the
    per-round log-probabilities of every stored trajectory are part of the state (checkpoints), so a
    resumed fit restores the rounds exactly.

    Args:
        env: registered env name ("racetrack", "gridworld", ...) or ``"gym:<gymnasium id>"``.
        env_kwargs: env kwargs (e.g. ``{"size": 50, "reward_seed": 0}``).
        num_demos: expert demonstrations (default: the paper's 10; with ``demos_path``: every one in the file,
            or this many of them drawn without replacement by the data seed).
        demo_horizon: their length (default: the paper's protocol for tabular envs, the file's horizon
            with ``demos_path``).
        demos_path: load demonstrations from a file written by ``Trajectories.save`` (or a shipped one,
            ``package://reirl_torch/data/<file>``), or a local Minari dataset ``minari:<dataset_id>``, instead.
        num_samples: N sampled trajectories for the importance-sampled ln Z.
        sample_horizon: their (longest) length (default = demo_horizon).
        num_envs: batched envs per collector worker.
        num_workers: collector processes per rank (TorchRL's ``MultiSyncCollector`` when > 1; tabular envs).
        num_shards: the sampled trajectories are this many shards, shard i collected with its own seed
            ``shard_seed(seed + 1, i)``; under a multi-process Trainer (``strategy="ddp"``) each rank
            collects and holds only its ``num_shards / world_size`` shards, and the dual is combined
            over ranks (``reirl_torch.objectives.distributed``). Default: the number of processes. The
            same ``num_shards`` gives the same data, hence the same fit, on any number of processes.
        seed: data seed; default: the ``seed_everything`` seed.
        resample_every: epochs between adaptive re-sampling rounds (0 = off, the paper's setting).
        max_rounds: at most this many adaptive rounds after the first samples (None: a round every
            ``resample_every`` epochs, up to the last epoch). With ``max_epochs = (max_rounds + 1) *
            resample_every`` the last ``resample_every`` epochs fit theta on all rounds and no round's
            policy is trained only to be thrown away.
        resample_size: trajectories per round (default num_samples).
        sampling_policy: pi of the first round: None (uniform over the action spec), a
            ``{"class_path": "reirl_torch...", "init_args": {...}}`` spec, or (from Python) any TensorDict
            module writing ``keys.ACTION`` and ``keys.SAMPLING_LOG_PROB``. A module is not saved in the
            checkpoint's hyper-parameters: pass it again to resume.
        baseline: U (see above).
        samples_path: read the first round's samples from this file instead of collecting them.
        round_trainer: model-free adaptive rounds: the registered trainer of each round's policy
            (``reirl_torch.adaptive.register_round_trainer``; "ppo": PPO on the current learned reward).
        round_kwargs: its keyword arguments (e.g. PPO's ``frames``).

    Example:
        >>> dm = REIRLDataModule(env="gym:Pendulum-v1", demos_path=None, num_samples=4, demo_horizon=20)  # doctest: +SKIP
    """

    def __init__(
        self,
        env: str = "racetrack",
        env_kwargs: dict | None = None,
        num_demos: int | None = None,
        demo_horizon: int | None = None,
        demos_path: str | None = None,
        num_samples: int = 100,
        sample_horizon: int | None = None,
        num_envs: int = 64,
        num_workers: int = 1,
        seed: int | None = None,
        resample_every: int = 0,
        resample_size: int | None = None,
        max_rounds: int | None = None,
        num_shards: int | None = None,
        sampling_policy: Any = None,
        baseline: Any = None,
        samples_path: str | None = None,
        round_trainer: str = "ppo",
        round_kwargs: dict | None = None,
    ) -> None:
        validation.check_hparams(
            {k: v for k, v in locals().items() if k not in ("self", "__class__")
             and not (k in ("sampling_policy", "baseline") and not _is_plain(v))},  # modules, from Python
            type(self).__init__,
        )
        super().__init__()
        self.save_hyperparameters(ignore=[n for n, v in (("sampling_policy", sampling_policy), ("baseline", baseline)) if not _is_plain(v)])
        if num_shards is not None and (num_shards < 1 or num_shards > num_samples):
            raise ValueError(f"num_shards must be in [1, num_samples={num_samples}], got {num_shards}.")
        self.num_shards = num_shards
        self.env = env
        self.env_kwargs = dict(env_kwargs or {})
        self.num_demos = num_demos
        self.demos_path = demos_path
        self.samples_path = samples_path
        self.num_samples = num_samples
        self.num_envs = num_envs
        self.num_workers = num_workers
        self.seed = seed
        self.resample_every = resample_every
        self.resample_size = resample_size or num_samples
        self.max_rounds = max_rounds
        self.round_trainer = round_trainer
        self.round_kwargs = dict(round_kwargs or {})
        self.sampling_policy_spec = sampling_policy
        self.baseline_spec = baseline
        for name, value in (("num_demos", num_demos), ("num_samples", num_samples), ("num_envs", num_envs)):
            if value is not None and int(value) < 1:
                raise ValueError(f"{name} must be >= 1, got {value}.")
        if resample_every < 0:
            raise ValueError(f"resample_every must be >= 0 (0 = no adaptive rounds), got {resample_every}.")
        from reirl_torch.protocol import PAPER_PROTOCOL

        proto = PAPER_PROTOCOL.get(env, {})
        self.demo_horizon = demo_horizon or proto.get("demo_horizon")
        if self.demo_horizon is None and demos_path is None:
            raise ValueError(
                f"demo_horizon is required for env {env!r} (no paper protocol default): the length of the expert's "
                "episodes (e.g. demo_horizon: 200), or give demos_path."
            )
        self.sample_horizon = sample_horizon or self.demo_horizon
        self.expert: Trajectories | None = None
        self.sampled: list[Trajectories] = []
        self.sampling_log_tables: list[torch.Tensor] = []  # tabular adaptive rounds: ln pi_m(a|s), [S, A] / [H, S, A]
        # model-free path: every round's policy, and ln pi_m(tau_j) [M, N] / ln U(tau_j) [N] of every trajectory
        self.round_policies: list[Any] = []
        self.round_log_probs: torch.Tensor | None = None
        self.baseline_log_probs: torch.Tensor | None = None
        self.round_states: list[dict] = []  # plain state of each model-free round's policy (checkpoints)
        self._batch: TensorDict | None = None
        self._pi0: Any = None
        self._baseline: Any = None

    # ------------------------------------------------------------------ env / policies
    @property
    def model(self):
        return env_model(self.env, self.env_kwargs)

    def rank_world(self) -> tuple[int, int]:
        """``(global_rank, world_size)`` of the attached Trainer (else of ``torch.distributed``; else (0, 1))."""
        trainer = getattr(self, "trainer", None)
        if trainer is not None:
            return int(trainer.global_rank), int(trainer.world_size)
        return world()

    @property
    def tabular(self) -> bool:
        """True on envs with an exact tabular model and the paper's default pi = U = uniform."""
        return self.model is not None

    @property
    def model_free(self) -> bool:
        """True when weights are tracked per trajectory and round (any env, any pi / U)."""
        return not (self.tabular and self.sampling_policy_spec is None and self.baseline_spec is None and self.samples_path is None)

    def env_fn(self, batch: int):
        return functools.partial(make_env, self.env, batch_size=[batch], **self.env_kwargs)

    def probe_env(self):
        """One (batch [1]) env, for its specs."""
        if getattr(self, "_probe", None) is None:
            self._probe = self.env_fn(1)()
        return self._probe

    def _build(self, spec: Any, role: str) -> Any:
        if not isinstance(spec, (dict, str)):
            return spec
        from reirl_torch.features.factory import build_component

        return build_component(spec, role=role)

    def sampling_policy(self) -> Any:
        """pi of the first round (built once)."""
        if self._pi0 is None:
            if self.sampling_policy_spec is None:
                from reirl_torch.policies import UniformActionPolicy, UniformPolicy

                if self.tabular:
                    self._pi0 = UniformPolicy(self.model.num_actions)
                else:
                    env = self.probe_env()
                    self._pi0 = UniformActionPolicy(env.action_spec, batch_dims=len(env.batch_size))
            else:
                self._pi0 = self._build(self.sampling_policy_spec, "sampling_policy")
        return self._pi0

    def baseline(self) -> Any:
        """U of Eq. (2); ``None`` means U = the first round's pi (``baseline="sampling"``)."""
        if self._baseline is None and self.baseline_spec != "sampling":
            if self.baseline_spec in (None, "uniform"):
                from reirl_torch.policies import UniformActionPolicy, UniformPolicy

                if self.tabular:
                    self._baseline = UniformPolicy(self.model.num_actions)
                else:
                    env = self.probe_env()
                    try:
                        self._baseline = UniformActionPolicy(env.action_spec, batch_dims=len(env.batch_size))
                    except ValueError as e:
                        raise ValueError(f"env {self.env!r}: {e}") from e
            else:
                self._baseline = self._build(self.baseline_spec, "baseline")
                if not (hasattr(self._baseline, "log_prob") or hasattr(self._baseline, "log_prob_td")):
                    raise TypeError(
                        f"baseline {type(self._baseline).__name__} must define log_prob(observation, action) or "
                        "log_prob_td(td) giving ln U(a|s)."
                    )
        return self._baseline

    # ------------------------------------------------------------------ data
    def setup(self, stage: str | None = None) -> None:
        if self.expert is not None:
            return
        seed = _global_seed(self.seed)
        self.expert = self._demonstrations(seed)
        if self.demo_horizon is None:
            self.demo_horizon = self.expert.horizon
            self.sample_horizon = self.sample_horizon or self.demo_horizon
        if not self.model_free:  # the paper's tabular setting: pi = U = uniform, weights 1 (unchanged)
            from reirl_torch.policies import UniformPolicy

            A = self.model.num_actions
            uniform = torch.full((self.model.num_states, A), -math.log(A))
            self.add_samples(UniformPolicy(A), uniform, self.num_samples, seed=seed + 1)
            return
        if self.samples_path:
            traj = Trajectories.load(resolve_path(self.samples_path, "samples_path"))
            if keys.SAMPLING_LOG_PROB not in traj.td.keys():
                raise ValueError(
                    f"samples file {self.samples_path} has no {keys.SAMPLING_LOG_PROB!r}: importance weights need "
                    "ln pi(a_t|s_t) of every recorded action."
                )
            self.add_round(self.sampling_policy() if self.sampling_policy_spec is not None else None, traj=traj)
        else:
            self.add_round(self.sampling_policy(), self.num_samples, seed=seed + 1)

    def _demonstrations(self, seed: int) -> Trajectories:
        if self.demos_path:
            from reirl_torch.interop import load_demonstrations_from

            return _subsample_demos(load_demonstrations_from(self.demos_path), self.num_demos, seed, self.demos_path)
        num_demos = 10 if self.num_demos is None else self.num_demos  # the paper's 10
        if self.tabular:
            from reirl_torch.protocol import expert_demonstrations

            return expert_demonstrations(self.model, num_demos=num_demos, horizon=self.demo_horizon, seed=seed)
        if _envs.has_expert(self.env):
            return self.collect(_envs.make_expert(self.env, **self.env_kwargs), num_demos, seed, self.demo_horizon, baseline=None)
        raise ValueError(
            f"env {self.env!r} has no exact expert and no registered one: give the demonstrations in a file "
            "(demos_path=..., written by Trajectories.save, or a tensordict memmap folder)."
        )

    def collect(self, policy: Any, num: int, seed: int, horizon: int | None = None, baseline: Any = "default") -> Trajectories:
        """``num`` trajectories under ``policy`` (with ln U recorded unless ``baseline=None``)."""
        from reirl_torch.collection import collect_episodes, collect_trajectories

        horizon = horizon or self.sample_horizon
        if baseline == "default":
            baseline = self.baseline()
        env_fn = self.env_fn(min(self.num_envs, num))
        if self.tabular:  # fixed horizon, no early termination
            return collect_trajectories(env_fn, policy, num, horizon, baseline=baseline, seed=seed, num_workers=self.num_workers)
        if self.num_workers > 1:
            raise ValueError(f"num_workers={self.num_workers}: episode collection on {self.env!r} runs in one process; set num_workers=1.")
        return collect_episodes(env_fn, policy, num, horizon, baseline=baseline, seed=seed)

    def _collect_shards(self, policy: Any, num: int, seed: int) -> Trajectories:
        """This rank's shards of ``num`` trajectories (shard i seeded ``shard_seed(seed, i)``, as the tabular path)."""
        rank, world_size = self.rank_world()
        num_shards = self.num_shards or world_size
        if num_shards == 1:
            return self.collect(policy, num, seed)
        if world_size > 1 and self.resample_every:
            raise ValueError(
                f"resample_every={self.resample_every} (adaptive sampling) is not supported on {world_size} "
                "processes yet: its mixture weights need every round's global sizes. Use one process or resample_every=0."
            )
        parts = []
        for shard in shards_of_rank(num_shards, rank, world_size):
            start, stop = shard_bounds(num, shard, num_shards)
            parts.append(self.collect(policy, stop - start, shard_seed(seed, shard)))
        return parts[0] if len(parts) == 1 else Trajectories.cat(parts)

    def add_samples(self, policy: torch.nn.Module, log_table: torch.Tensor, num: int, seed: int) -> Trajectories:
        """Collect this rank's shards of ``num`` trajectories under ``policy`` (ln pi(a|s) table ``log_table``), keep them.

        The ``num`` trajectories are ``num_shards`` shards; shard i is collected with ``shard_seed(seed, i)``.
        """
        from reirl_torch.collection import collect_trajectories

        rank, world_size = self.rank_world()
        if world_size > 1 and self.resample_every:
            raise ValueError(
                f"resample_every={self.resample_every} (adaptive sampling) is not supported on {world_size} "
                "processes yet: its mixture weights need every round's global sizes. Use one process or resample_every=0."
            )
        num_shards = self.num_shards or world_size
        parts = []
        for shard in shards_of_rank(num_shards, rank, world_size):
            start, stop = shard_bounds(num, shard, num_shards)
            parts.append(
                collect_trajectories(
                    self.env_fn(min(self.num_envs, stop - start)), policy, stop - start, self.sample_horizon,
                    seed=shard_seed(seed, shard), num_workers=self.num_workers,
                )
            )
        traj = parts[0] if len(parts) == 1 else Trajectories.cat(parts)
        self.sampled.append(traj)
        self.sampling_log_tables.append(log_table.to(torch.float64))
        self._batch = None
        return traj

    def add_round(
        self, policy: Any, num: int | None = None, seed: int = 0, traj: Trajectories | None = None, state: dict | None = None
    ) -> Trajectories:
        """Model-free rounds: collect ``num`` trajectories under ``policy`` (or take ``traj``) and update
        the ``[M, N]`` table of ln pi_m(tau_j), for the new trajectories under every earlier round's
        policy and for every stored trajectory under the new policy.

        Args:
            policy: this round's pi_m (None only for samples read from a file in round 0, whose policy is
                unknown: then no further rounds can be added).
            num: trajectories to collect.
            seed: collection seed.
            traj: already collected trajectories (their ``keys.SAMPLING_LOG_PROB`` is pi_m's).
            state: plain description of the policy (stored in checkpoints to rebuild it on resume).
        """
        from reirl_torch.collection import baseline_log_prob, policy_log_prob

        if self.round_policies and any(p is None for p in self.round_policies):
            raise ValueError("the first round's samples came from a file with an unknown policy: adaptive rounds need it; pass sampling_policy.")
        collected = traj is None
        if collected:
            traj = self._collect_shards(policy, int(num), seed)
        if self.sampled:
            first = set(self.sampled[0].td.keys(True, True))
            if set(traj.td.keys(True, True)) != first:
                common = first & set(traj.td.keys(True, True))
                traj = Trajectories(traj.td.select(*common), validate=False)
                for i, t in enumerate(self.sampled):
                    self.sampled[i] = Trajectories(t.td.select(*common), validate=False)
        td = traj.td
        mask = traj.mask
        f64 = torch.float64

        def total(lp: torch.Tensor, t: TensorDictBase = td, m: torch.Tensor = mask) -> torch.Tensor:
            lp = lp.reshape(m.shape).to(f64)
            if torch.isnan(lp[m]).any():
                raise ValueError("a policy gave NaN log-probabilities for recorded actions.")
            return torch.where(m, lp, torch.zeros((), dtype=f64)).sum(-1)

        own = total(td.get(keys.SAMPLING_LOG_PROB))  # recorded by the collector: the executed action's ln pi_m
        if self.baseline_spec == "sampling":
            log_u = own if not self.sampled else total(policy_log_prob(self.round_policies[0], td))
        elif collected:  # the collector recorded ln U of the executed actions
            log_u = total(td.get(keys.BASELINE_LOG_PROB))
        else:  # read from a file: evaluate our U on its recorded actions
            lu = baseline_log_prob(self.baseline(), td)
            td.set(keys.BASELINE_LOG_PROB, torch.where(mask, lu.to(torch.float32), 0.0))
            log_u = total(lu)
        rows_new = [total(policy_log_prob(p, td)) for p in self.round_policies] + [own]
        if self.sampled:
            old = Trajectories.cat(self.sampled)
            col_old = total(policy_log_prob(policy, old.td), old.td, old.mask)
            table = torch.cat([torch.cat([self.round_log_probs, col_old[None]], 0), torch.stack(rows_new)], 1)
            self.baseline_log_probs = torch.cat([self.baseline_log_probs, log_u])
        else:
            table = own[None]
            self.baseline_log_probs = log_u
        self.round_log_probs = table
        self.sampled.append(traj)
        self.round_policies.append(policy)
        self.round_states.append(dict(state or {}))
        self._batch = None
        return traj

    def round_sizes(self) -> list[int]:
        return [len(t) for t in self.sampled]

    def mixture_log_weights(self) -> torch.Tensor:
        """``[N]`` ln U(tau) - ln sum_m (N_m/N) pi_m(tau) over all kept rounds."""
        if self.model_free:
            from reirl_torch.adaptive import mixture_of_rounds

            return mixture_of_rounds(self.baseline_log_probs, self.round_log_probs, self.round_sizes())
        from reirl_torch.adaptive import mixture_log_weights

        td = Trajectories.cat(self.sampled).td
        S, A = self.model.num_states, self.model.num_actions
        return mixture_log_weights(
            td.get(keys.STATE), td.get(keys.ACTION), td.get(keys.STEP_COUNT), td.get(keys.MASK),
            self.sampling_log_tables, [len(t) for t in self.sampled], torch.full((S, A), -math.log(A)),
        )

    def batch(self) -> TensorDict:
        if self._batch is None:
            sampled = Trajectories.cat(self.sampled)
            content = {keys.EXPERT: self.expert.td, keys.SAMPLED: sampled.td}
            if len(self.sampled) > 1 or self.model_free:
                content[keys.LOG_WEIGHTS] = self.mixture_log_weights().to(torch.get_default_dtype())
            self._batch = TensorDict(content, [])
        return self._batch

    def train_dataloader(self) -> DataLoader:
        return DataLoader([0], batch_size=1, collate_fn=lambda _: self.batch(), num_workers=0)

    def state_dict(self) -> dict:
        """The adaptively added rounds are part of the fit's state: a resumed fit must see them.

        Stored as plain tensors (checkpoints load with ``weights_only=True``): the trajectories of every
        round after the first (regenerated from the seed), the tabular rounds' log-policy tables, and on
        the model-free path the ``[M, N]`` ln pi_m(tau_j) table, ln U(tau_j) and each round policy's
        plain state (e.g. its config and weights).
        """
        out = {
            "rounds": [t.td.to_dict() for t in self.sampled[1:]],
            "batch_sizes": [list(t.td.batch_size) for t in self.sampled[1:]],
            "log_tables": self.sampling_log_tables[1:],
        }
        if self.model_free and self.round_log_probs is not None:
            out["round_log_probs"] = self.round_log_probs.clone()
            out["baseline_log_probs"] = self.baseline_log_probs.clone()
            out["round_states"] = self.round_states[1:]
        return out

    def load_state_dict(self, state: dict) -> None:
        if self.expert is None:
            self.setup("fit")
        del self.sampled[1:], self.sampling_log_tables[1:], self.round_policies[1:], self.round_states[1:]
        for data, size in zip(state.get("rounds", []), state.get("batch_sizes", [])):
            self.sampled.append(Trajectories(TensorDict.from_dict(data, batch_size=size), validate=False))
        self.sampling_log_tables.extend(state.get("log_tables", []))  # tabular rounds (empty on the model-free path)
        if "round_log_probs" in state:
            from reirl_torch.adaptive import rebuild_round_policy

            self.round_log_probs = state["round_log_probs"]
            self.baseline_log_probs = state["baseline_log_probs"]
            for st in state.get("round_states", []):
                self.round_policies.append(rebuild_round_policy(self, st))
                self.round_states.append(st)
        self._batch = None


class REIRLModule(L.LightningModule):
    """RE-IRL fit of theta (and of a learnable feature map's weights) by minimizing ``REIRLLoss``.

    Args:
        env: registered env name; the tabular model supplies the "model"/"onehot" features.
        env_kwargs: env kwargs.
        features: feature spec (``"model"``, ``"onehot"`` or a ``class_path`` dict, see
            ``reirl_torch.features.factory``).
        gamma: discount of the feature counts (default: the env model's gamma).
        epsilon: slack of constraint (3); ignored when ``hoeffding_delta`` is set.
        hoeffding_delta: set epsilon by Hoeffding's bound (section 4.1) with this delta, from the
            number and length of the demonstrations and the feature ranges seen in the data.
        optimizer: ``"lbfgs"`` (full batch; one epoch = one L-BFGS step of ``lbfgs_max_iter`` iterations)
            or ``"adam"`` or ``"subgradient"`` (the paper's Eq. (8) ascent from theta = 0 with a fixed step
            size ``lr``, ``alpha_i = +1`` at ``theta_i = 0`` (:class:`reirl_torch.fit.Eq8Subgradient`);
            ``subgradient_steps`` steps per epoch, so ``max_epochs * subgradient_steps`` in all) or
            ``"proximal"`` (fixed feature maps: proximal gradient with exact soft thresholding of
            ``sum_i eps_i |theta_i|``, :class:`reirl_torch.fit.ProximalGradient`, ``lbfgs_max_iter``
            updates per epoch; use it when ``epsilon`` or ``hoeffding_delta`` is set: L-BFGS treats the
            kinks at theta_i = 0 as smooth, can stall, and then warns at the end of the fit).
            ``"bilevel"`` (learnable feature maps): every step solves theta*(phi) exactly for the current
            feature weights phi (:func:`reirl_torch.fit.fit_reirl`, to ``residual_tol``, warm-started), then
            takes one Adam step on phi along the partial gradient of -g at theta* (the envelope theorem:
            ``d/dphi min_theta L(theta, phi) = dL/dphi (theta*(phi), phi)``, no unrolling). The reward's scale
            is then the optimum's, never lr x epochs.
        lr: learning rate (subgradient: the fixed step size; proximal: the initial step, adapted; bilevel:
            Adam's on phi).
        lbfgs_max_iter: inner iterations per L-BFGS step (proximal: updates per epoch).
        weight_decay: L2 on the feature map's weights (Adam only).
        l2: ``l2/2 |theta|^2`` added to -g(theta) (not in the paper; ``REIRLLoss(l2=...)``; None:
            :data:`reirl_torch.fit.DEFAULT_L2` = 1.0, or 0 for ``optimizer="subgradient"``, the paper's
            schedule, as in :func:`reirl_torch.fit.fit_reirl`): keeps theta finite when the expert's counts lie outside
            the convex hull of the sampled counts, where the dual is unbounded.
        regularization: None (``l2`` and ``epsilon`` as given) or ``"auto"``: at the start of the fit, choose
            ``l2`` and an epsilon scale by the K-fold held-out rule of :func:`reirl_torch.selection.select_regularization`
            (default grid :data:`reirl_torch.selection.DEFAULT_GRID`: l2 in {0.01, 0.1, 1, 10, 100, 1000} x
            epsilon scale {0, 1}, 5 folds over the demonstrations and the samples); the table is
            ``selection`` and is saved in the checkpoint. Needs a fixed feature map.
        l2_on: ``"theta"`` (default): the prior is ``l2/2 |theta|^2``. ``"reward"`` (``optimizer="bilevel"`` with
            ``MLPFeatures``, epsilon = 0): the prior is ``l2/2`` times the mean squared reward ``(theta . f(u))^2``
            over the distinct inputs u of the data (:class:`reirl_torch.features.mlp.RewardPrior`), the same for
            every feature weights phi that give the same reward, so the outer steps cannot shrink it by rescaling
            or aligning the features. The fit then also stops on the outer problem: at the first step whose
            reward, as a reward of the inputs themselves, meets Eq. (7) to ``residual_tol``
            (``outer_residual``; no feature map can do better), and no step is taken on phi there.
        residual_tol: (default :data:`MODULE_RESIDUAL_TOL`) the fit stops (``trainer.should_stop``) at the end
            of the first epoch whose Eq. (7)
            residual, relative to the counts' unit, is at most this (no adaptive round pending); ``max_epochs``
            is only a safety cap. ``fit_diagnostics`` then says whether it converged.
        subgradient_steps: Eq. (8) steps per epoch (``optimizer="subgradient"`` only).
        max_theta_norm: |theta| beyond which the dual is taken to be unbounded on these samples
            (:class:`UnboundedDualError`, saying what to change); None disables the check.
        ess_warn_fraction: an effective sample size below this fraction of N is warned about once per fit
            and recorded in ``low_ess`` / ``min_ess_fraction``.
        trusted_modules: modules a ``class_path`` feature spec may come from (default ``["reirl_torch"]``);
            add your own package to use its feature maps from YAML. Checkpoints record the class paths
            they need; loading one checks them against the *loader's* list, not this saved one.

    Diagnostics logged at every step: ``negative_dual``, ``loss_l2``, ``ess``, ``ess_fraction``,
    ``feature_gap``, ``max_weight``, ``log_weight_spread`` (max - min of ln U(tau)/pi(tau)), ``theta_norm``;
    ``history`` keeps them (with theta and the number of samples) at the end of every epoch, so an
    adaptive fit's rounds can be read back after it.
    Learnable ``MLPFeatures`` get their input normalization from the demonstrations and the first samples
    at the start of the fit (buffers: saved in the checkpoint, restored on resume).
    """

    def __init__(
        self,
        env: str = "racetrack",
        env_kwargs: dict | None = None,
        features: str | dict = "model",
        gamma: float | None = None,
        epsilon: float = 0.0,
        hoeffding_delta: float | None = None,
        optimizer: str = "lbfgs",
        lr: float = 1.0,
        lbfgs_max_iter: int = 20,
        weight_decay: float = 0.0,
        l2: float | None = None,
        subgradient_steps: int = 1,
        max_theta_norm: float | None = 1e4,
        ess_warn_fraction: float = ESS_WARN_FRACTION,
        trusted_modules: list[str] | None = None,
        regularization: str | None = None,
        residual_tol: float = MODULE_RESIDUAL_TOL,
        l2_on: str = "theta",
    ) -> None:
        trusted = list(DEFAULT_TRUSTED_MODULES if trusted_modules is None else trusted_modules)
        check_trusted(feature_class_paths(features), trusted, where="REIRLModule(features=...)")  # before any import
        validation.check_hparams({k: v for k, v in locals().items() if k not in ("self", "__class__", "trusted")}, type(self).__init__)
        super().__init__()
        self.save_hyperparameters()
        if int(subgradient_steps) < 1:
            raise ValueError(f"subgradient_steps must be >= 1, got {subgradient_steps}.")
        if max_theta_norm is not None and not max_theta_norm > 0:
            raise ValueError(f"max_theta_norm must be > 0 or None, got {max_theta_norm}.")
        model = env_model(env, env_kwargs)
        validation.check_features_for_env(features, env, model)
        self.feature_map = build_feature_map(features, model, trusted)
        if optimizer == "proximal" and self._learnable_features():
            raise ValueError(
                "REIRLModule(optimizer='proximal') fits theta alone (the dual is convex in theta only); these "
                f"features have learnable weights ({type(self.feature_map).__name__}). Use optimizer='adam' "
                "(or 'subgradient') for a learnable feature map.")
        gamma = gamma if gamma is not None else (model.gamma if model is not None else 0.99)
        if l2 is None:
            l2 = 0.0 if optimizer == "subgradient" else DEFAULT_L2
        validation.check_l2_on(l2_on, optimizer, self.feature_map, epsilon, hoeffding_delta, l2, regularization)
        self.loss = REIRLLoss(self.feature_map, gamma=gamma, epsilon=epsilon, l2=l2)
        self.outer_residual: float | None = None
        """``l2_on="reward"``: the outer problem's residual at the last inner solve (``RewardPrior.outer_residual``)."""
        self._reward_prior: tuple[int, Any] | None = None
        self._counts_cache: tuple[int, torch.Tensor, torch.Tensor] | None = None
        self.diagnostics: dict[str, float] = {}
        self.low_ess = False
        self.min_ess_fraction: float | None = None
        self._ess_warned = False
        self.history: list[dict] = []
        self.fit_diagnostics: FitDiagnostics | None = None
        """Trust diagnostics of the last fit (set at its end; saved in checkpoints)."""
        self.selection: dict | None = None
        """The held-out selection table of ``regularization="auto"`` (saved in checkpoints)."""

    @property
    def theta(self) -> torch.Tensor:
        return self.loss.theta

    @property
    def model(self):
        return env_model(self.hparams.env, self.hparams.env_kwargs)

    def reward(self) -> LinearReward:
        """The learned reward theta . f as a TensorDict module (e.g. for PPO or a planner)."""
        return LinearReward(self.feature_map, self.theta.detach())

    def _learnable_features(self) -> bool:
        return any(p.requires_grad for p in self.feature_map.parameters())

    def _inputs(self, batch: TensorDict) -> TensorDict:
        """For fixed feature maps the counts are computed once per data batch and cached."""
        if self._learnable_features():
            return batch
        if self._counts_cache is None or self._counts_cache[0] != id(batch):
            with torch.no_grad():
                expert = self.loss.counts(batch[keys.EXPERT])
                expert = global_mean(expert) if self.loss.distributed else expert.mean(0)
                sampled = Trajectories(batch[keys.SAMPLED], validate=False)
                counts = self.loss.counts(sampled)
                lw = batch.get(keys.LOG_WEIGHTS, None)
                if lw is None:
                    lw = sampled.log_importance_weights()
            content = {keys.EXPERT_COUNTS: expert, keys.SAMPLE_COUNTS: counts}
            if lw is not None:
                content[keys.LOG_WEIGHTS] = lw
            self._counts_cache = (id(batch), TensorDict(content, []), batch)
        return self._counts_cache[1]

    def setup(self, stage: str) -> None:
        """Checkpoints of this module are written atomically (see :class:`AtomicCheckpointIO`)."""
        strategy = self.trainer.strategy
        if type(getattr(strategy, "checkpoint_io", None)) is TorchCheckpointIO:
            strategy.checkpoint_io = AtomicCheckpointIO()

    def _fit_normalization(self, dm: REIRLDataModule) -> None:
        """Input statistics of every (not yet fitted) MLPFeatures from the demos and the samples."""
        mlps = [m for m in self.feature_map.modules() if isinstance(m, MLPFeatures) and m.normalize and not m.normalization_fitted]
        for m in mlps:
            m.update_normalization(dm.expert.td, dm.expert.mask)  # replicated on every rank: counted once
            samples = torch.zeros_like(m.input_moments(dm.expert.td, dm.expert.mask))
            for traj in dm.sampled:
                samples = m.combine_moments(samples, m.input_moments(traj.td, traj.mask))
            if self.loss.distributed:  # every rank's shard of the samples, combined in rank order
                gathered = [torch.empty_like(samples) for _ in range(self.trainer.world_size)]
                torch.distributed.all_gather(gathered, samples)
                samples = gathered[0]
                for other in gathered[1:]:
                    samples = m.combine_moments(samples, other)
            m.merge_moments(samples)
        if mlps:
            self._counts_cache = None

    def on_fit_start(self) -> None:
        # under a multi-process strategy each rank holds a shard of the samples: the dual is combined
        # over ranks, every rank computes the same global loss, DDP averages the gradients (exact)
        self.loss.distributed = self.trainer.world_size > 1
        self._counts_cache = None
        dm = self.trainer.datamodule
        self.low_ess, self.min_ess_fraction, self._ess_warned = False, None, False
        if dm is not None and getattr(dm, "expert", None) is not None:
            self._fit_normalization(dm)
        if self.hparams.hoeffding_delta is not None and dm is not None:
            expert = dm.expert
            with torch.no_grad():  # the ranges over valid steps only (padding is not a visited state)
                lo, hi = zip(*(t.to(self.device).feature_range(self.feature_map)
                               for t in (expert, Trajectories.cat(dm.sampled))))
            fmin, fmax = torch.stack(lo).min(0).values, torch.stack(hi).max(0).values
            if self.loss.distributed:  # the feature ranges over every rank's samples
                torch.distributed.all_reduce(fmin, op=torch.distributed.ReduceOp.MIN)
                torch.distributed.all_reduce(fmax, op=torch.distributed.ReduceOp.MAX)
            eps = hoeffding_epsilon(len(expert), self.hparams.hoeffding_delta, self.loss.gamma, expert.horizon, fmin, fmax)
            self.loss.epsilon.copy_(eps.to(self.loss.epsilon.dtype))
        if self.hparams.regularization == "auto" and dm is not None:
            if self.selection is None:
                self._select_regularization(dm)
            elif self.hparams.hoeffding_delta is not None:  # resumed: epsilon was just recomputed from delta
                self.loss.epsilon.mul_(float(self.selection["choice"]["epsilon_scale"]))

    def _select_regularization(self, dm: REIRLDataModule) -> None:
        """``regularization="auto"``: the held-out rule on this data, then ``l2``/``epsilon`` set to its choice."""
        from reirl_torch.selection import select_regularization

        if self._learnable_features() or self.loss.distributed:
            raise ValueError("REIRLModule(regularization='auto') needs a fixed feature map on one process (it refits "
                             "theta for every fold and setting); set model.l2 by hand for learnable features or DDP.")
        batch = dm.batch()
        with torch.no_grad():
            demos = self.loss.counts(batch[keys.EXPERT])
            sampled = Trajectories(batch[keys.SAMPLED], validate=False)
            counts = self.loss.counts(sampled)
            lw = batch.get(keys.LOG_WEIGHTS, None)
            if lw is None:
                lw = sampled.log_importance_weights()
        table = select_regularization(demos, counts, lw, self.loss.epsilon.detach(), seed=_global_seed(dm.seed))
        self.selection = table
        self.loss.l2 = float(table["choice"]["l2"])
        self.loss.epsilon.mul_(float(table["choice"]["epsilon_scale"]))

    def current_diagnostics(self, hull_test: bool = True) -> FitDiagnostics | None:
        """:func:`~reirl_torch.objectives.diagnostics.fit_diagnostics` of theta on the current data (None off a
        single process or before any batch); ``hull_test=False`` skips the LP where ``l2 > 0`` makes it
        informational only (checkpoints written during the fit)."""
        cache = self._counts_cache
        if self.loss.distributed:
            return None
        if self.hparams.l2_on == "reward" and getattr(self, "_last_batch", None) is not None and self._reward_prior is not None:
            # the prior is the plain l2 in the whitened basis (RewardPrior): Eq. (7) there
            prior = self._reward_prior[1]
            fe, fs, R, S = prior.whitened_counts(self.feature_map)
            lw = self._batch_counts(self._last_batch)[2]
            theta = S * (R.T @ self.theta.detach().to(torch.float64))
            return fit_diagnostics(theta, fe, fs, None if lw is None else lw.detach(), 0.0, l2=float(self.loss.l2),
                                   tolerance=self.hparams.residual_tol, hull_test=hull_test)
        if cache is None:
            batch = getattr(self, "_last_batch", None)
            if batch is None:
                return None
            fe, fs, lw = self._batch_counts(batch)
        else:
            inputs = cache[1]
            fe, fs, lw = inputs[keys.EXPERT_COUNTS], inputs[keys.SAMPLE_COUNTS], inputs.get(keys.LOG_WEIGHTS, None)
        return fit_diagnostics(self.theta.detach(), fe.detach(), fs.detach(), None if lw is None else lw.detach(),
                               self.loss.epsilon.detach(), l2=float(self.loss.l2), tolerance=self.hparams.residual_tol,
                               hull_test=hull_test)

    def check_bounded(self, loss: torch.Tensor | None = None) -> None:
        """Raise :class:`UnboundedDualError` when theta has run off (|theta| > max_theta_norm) or the loss
        is not finite: the dual is unbounded on these samples."""
        limit = self.hparams.max_theta_norm
        norm = float(self.theta.detach().norm())
        if self.hparams.l2_on == "reward" and self._reward_prior is not None:
            # the prior bounds the reward, not theta (nearly collinear features need a large theta for a finite
            # reward): the check is on the root mean squared reward over the inputs
            with torch.no_grad():
                norm = float(self._reward_prior[1].mean_squared_reward(self.feature_map, self.theta.detach()).sqrt())
        bad_loss = loss is not None and not bool(torch.isfinite(loss.detach()))
        if bad_loss or (limit is not None and norm > limit) or not math.isfinite(norm):
            l2 = self.loss.l2
            raise UnboundedDualError(
                f"the RE-IRL dual looks unbounded on these samples: "
                + ("the RMS reward on the inputs" if self.hparams.l2_on == "reward" else "|theta|") + f" = {norm:.3g}"
                + (f" > max_theta_norm = {limit:g}" if limit is not None and norm > limit else "")
                + (f", loss = {float(loss.detach()):.3g}" if bad_loss else "")
                + f" (epoch {self.current_epoch}, l2 = {l2:g}). The expert's feature counts lie outside the convex hull "
                "of the sampled counts, so -g(theta) -> -inf as theta grows. Change one of: add or raise l2 "
                "(model.l2, e.g. 1.0), sample more trajectories (data.num_samples), sample closer to the expert "
                "(adaptive rounds: data.resample_every), use a baseline U / sampling policy that covers the expert's "
                "behaviour, or use fewer / bounded features."
            )

    def _batch_counts(self, batch: TensorDict) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """``(f_hat [k], sample counts [N, k], ln U/pi [N])`` of a batch under the current feature map."""
        with torch.no_grad():
            fe = self.loss.counts(batch[keys.EXPERT]).mean(0)
            sampled = Trajectories(batch[keys.SAMPLED], validate=False)
            fs = self.loss.counts(sampled)
            lw = batch.get(keys.LOG_WEIGHTS, None)
            if lw is None:
                lw = sampled.log_importance_weights()
        return fe, fs, lw

    def _solve_theta(self, batch: TensorDict) -> None:
        """Bilevel inner problem: theta*(phi) for the current feature weights, exactly (to residual_tol)."""
        from reirl_torch.fit import fit_reirl

        fe, fs, lw = self._batch_counts(batch)
        theta0 = self.theta.detach().to(torch.float64)
        if self.hparams.l2_on == "reward":  # l2/2 mean_u r(u)^2: the plain l2 on the whitened counts (RewardPrior)
            from reirl_torch.features.mlp import RewardPrior

            if self._reward_prior is None or self._reward_prior[0] != id(batch):
                self._reward_prior = (id(batch), RewardPrior.from_trajectories(
                    self.feature_map, Trajectories(batch[keys.EXPERT], validate=False),
                    Trajectories(batch[keys.SAMPLED], validate=False), self.loss.gamma))
            prior = self._reward_prior[1]
            fe_w, fs_w, R, S = prior.whitened_counts(self.feature_map)
            init = S * (R.T @ theta0) if bool(torch.isfinite(theta0).all()) else None
            res = fit_reirl(fe_w, fs_w, lw, 0.0, l2=float(self.loss.l2), tol=self.hparams.residual_tol, theta_init=init,
                            warn=False, hull_test=False)
            theta = R @ (res.theta / S)
            with torch.no_grad():
                self.loss.theta.copy_(theta.to(self.loss.theta.dtype))
            self._inner_status = res.status
            self.outer_residual = prior.outer_residual(self.feature_map, theta, lw, float(self.loss.l2))
            return
        res = fit_reirl(fe, fs, lw, self.loss.epsilon.detach(), l2=float(self.loss.l2), tol=self.hparams.residual_tol,
                        theta_init=theta0 if bool(torch.isfinite(theta0).all()) else None, warn=False,
                        optimizer="proximal" if bool((self.loss.epsilon > 0).any()) else "lbfgs", hull_test=False)
        with torch.no_grad():
            self.loss.theta.copy_(res.theta.to(self.loss.theta.dtype))
        self._inner_status = res.status

    def training_step(self, batch: TensorDict, batch_idx: int) -> torch.Tensor:
        # |theta| is checked after each optimizer step (on_train_epoch_end), not here: an L-BFGS line search
        # may try (and reject) far points
        self._last_batch = batch
        if self.hparams.optimizer == "bilevel":
            if self.loss.distributed:
                raise ValueError("REIRLModule(optimizer='bilevel') runs on one process; use optimizer='adam' under DDP.")
            self._solve_theta(batch)
        out = self.loss(self._inputs(batch))
        loss = out["loss_dual"] + out["loss_l2"] if self.loss.l2 else out["loss_dual"]
        outer_done = False
        if self.hparams.l2_on == "reward":  # the prior on the reward, differentiable in phi (theta* fixed: envelope)
            out["loss_l2"] = 0.5 * float(self.loss.l2) * self._reward_prior[1].mean_squared_reward(
                self.feature_map, self.theta.detach())
            loss = out["loss_dual"] + out["loss_l2"]
            outer_done = self.outer_residual is not None and self.outer_residual <= self.hparams.residual_tol
        if not bool(torch.isfinite(loss.detach())):
            self.check_bounded(loss)
        logged = {
            "negative_dual": out["loss_dual"].detach(),
            "loss_l2": out["loss_l2"].detach(),
            **{k: out[k] for k in ("ess", "ess_fraction", "feature_gap", "max_weight", "log_weight_spread", "theta_norm")},
        }
        if self.outer_residual is not None:
            logged["outer_residual"] = torch.tensor(self.outer_residual)
        self.diagnostics = {k: float(v) for k, v in logged.items()}
        frac = self.diagnostics["ess_fraction"]
        self.min_ess_fraction = frac if self.min_ess_fraction is None else min(self.min_ess_fraction, frac)
        if frac < self.hparams.ess_warn_fraction:
            self.low_ess = True
            if not self._ess_warned:
                self._ess_warned = True
                warnings.warn(
                    f"RE-IRL fit: effective sample size {self.diagnostics['ess']:.1f} of N = {int(out['num_samples'])} "
                    f"({100 * frac:.1f}% < {100 * self.hparams.ess_warn_fraction:g}%) at epoch {self.current_epoch}: "
                    "ln Z(theta) rests on a few trajectories (spread of ln w: "
                    f"{self.diagnostics['log_weight_spread']:.3g} nats). Sample more, sample closer to the expert "
                    "(data.resample_every), shorten the horizon, or use a baseline U closer to pi.",
                    RuntimeWarning,
                    stacklevel=2,
                )
        self.log_dict(
            logged, prog_bar=True, on_step=True, on_epoch=False, batch_size=1,
            sync_dist=self.loss.distributed,  # the values are already global: averaging keeps them
        )
        if outer_done:  # the outer problem is solved: no step on phi (and the fit stops at this epoch's end)
            return None
        return loss

    def on_fit_end(self) -> None:
        cache = self._counts_cache
        if cache is not None and not self.loss.distributed and bool((self.loss.epsilon > 0).any()):
            inputs = cache[1]
            fe, fs, lw = inputs[keys.EXPERT_COUNTS], inputs[keys.SAMPLE_COUNTS], inputs.get(keys.LOG_WEIGHTS, None)
            if theta_zero_is_optimal(fe, fs, lw, self.loss.epsilon):
                warnings.warn(ZERO_THETA_WARNING, RuntimeWarning, stacklevel=2)
            elif self.hparams.optimizer == "lbfgs":
                residual = optimality_residual(self.theta, fe, fs, lw, self.loss.epsilon, l2=float(self.loss.l2))
                if residual > 1e-3 * (1.0 + float(fe.abs().max())):
                    warnings.warn(
                        f"REIRLModule(optimizer='lbfgs'): with epsilon > 0 the dual has kinks at theta_i = 0 that "
                        f"L-BFGS treats as smooth; theta is {residual:.3g} away from Eq. (7)'s optimality condition "
                        "(reirl_torch.fit.optimality_residual). Fit the same counts exactly with "
                        "reirl_torch.fit.fit_reirl(..., optimizer='proximal'), or use optimizer='subgradient' "
                        "(the paper's Eq. 8 ascent).", RuntimeWarning, stacklevel=2)
        if self.hparams.optimizer == "bilevel" and getattr(self, "_last_batch", None) is not None:
            self._solve_theta(self._last_batch)  # theta*(phi) for the final feature weights
        self.fit_diagnostics = self.current_diagnostics()
        if self.fit_diagnostics is not None:
            warn_if_untrusted(self.fit_diagnostics, "REIRLModule", stacklevel=2)
        if self.hparams.l2_on == "reward" and self.outer_residual is not None and self.outer_residual > self.hparams.residual_tol:
            warnings.warn(
                f"REIRLModule(l2_on='reward'): the outer problem did not converge: the reward's Eq. (7) residual on the "
                f"data's {self._reward_prior[1].num_inputs} distinct inputs is {self.outer_residual:.3g} > residual_tol = "
                f"{self.hparams.residual_tol:g} after {self.current_epoch} epochs. Raise trainer.max_epochs, or give the "
                "feature map more features than there are distinct inputs (num_features); with continuous inputs "
                "the residual need not reach the tolerance.", RuntimeWarning, stacklevel=2)
        self._last_batch = None
        self._reward_prior = None
        self.loss.distributed = False  # a loss evaluated later on one rank must not wait for the others
        self._counts_cache = None

    def _rounds_pending(self, dm) -> bool:
        if dm is None or not getattr(dm, "resample_every", 0):
            return False
        max_rounds = getattr(dm, "max_rounds", None)
        return max_rounds is None or len(dm.sampled) - 1 < max_rounds

    def on_train_epoch_end(self) -> None:
        self.check_bounded()
        dm = self.trainer.datamodule
        # convergence, not budgets: stop at the first epoch that meets the residual tolerance (for a learnable
        # feature map this is theta's optimality for the current features)
        if not self.loss.distributed and not self._rounds_pending(dm) and self.hparams.optimizer != "bilevel":
            # (bilevel: theta is optimal for the current features after every step; the outer problem on phi
            # is non-convex and runs to max_epochs)
            diag = self.current_diagnostics_residual()
            if diag is not None and diag <= self.hparams.residual_tol:
                self.trainer.should_stop = True
        if (self.hparams.optimizer == "bilevel" and self.hparams.l2_on == "reward" and not self._rounds_pending(dm)
                and self.outer_residual is not None and self.outer_residual <= self.hparams.residual_tol):
            self.trainer.should_stop = True  # the outer problem's Eq. (7) holds on the inputs (RewardPrior)
        self.history.append({  # this epoch's fit, before any round it triggers adds samples
            "epoch": int(self.current_epoch),
            "num_samples": sum(len(t) for t in dm.sampled) if dm is not None and getattr(dm, "sampled", None) else None,
            "theta": [float(t) for t in self.theta.detach().cpu()],
            **self.diagnostics,
        })
        if dm is None or not getattr(dm, "resample_every", 0):
            return
        if (self.current_epoch + 1) % dm.resample_every:
            return
        if getattr(dm, "max_rounds", None) is not None and len(dm.sampled) - 1 >= dm.max_rounds:
            return
        if dm.model_free:
            from reirl_torch.adaptive import model_free_round

            model_free_round(self, dm)
            self._counts_cache = None
            return
        from reirl_torch.adaptive import TimeIndexedPolicy, reirl_trajectory_policy
        from reirl_torch.rewards import outcome_reward_table

        model = dm.model
        reward = outcome_reward_table(model, self.feature_map, self.theta)
        log_pi = reirl_trajectory_policy(model, reward, dm.sample_horizon, gamma=self.loss.gamma)  # [H, S, A]
        seed = _global_seed(dm.seed) + 1000 * (len(dm.sampled) + 1)
        dm.add_samples(TimeIndexedPolicy(log_pi), log_pi, dm.resample_size, seed=seed)
        self._counts_cache = None

    def configure_optimizers(self):
        if self.hparams.optimizer == "lbfgs":
            return torch.optim.LBFGS(
                self.parameters(), lr=self.hparams.lr, max_iter=self.hparams.lbfgs_max_iter, history_size=20,
                line_search_fn="strong_wolfe", tolerance_grad=1e-9, tolerance_change=1e-12,
            )
        if self.hparams.optimizer == "proximal":
            from reirl_torch.fit import ProximalGradient

            return ProximalGradient([self.loss.theta], epsilon=self.loss.epsilon, lr=self.hparams.lr,
                                    steps_per_call=self.hparams.lbfgs_max_iter)
        if self.hparams.optimizer == "bilevel":
            rest = [p for p in self.feature_map.parameters() if p.requires_grad]
            if not rest:
                raise ValueError("REIRLModule(optimizer='bilevel') learns a feature map; these features are fixed: use "
                                 "optimizer='lbfgs' (theta alone is a convex problem).")
            return torch.optim.Adam(rest, lr=self.hparams.lr, weight_decay=self.hparams.weight_decay)
        if self.hparams.optimizer == "subgradient":
            from reirl_torch.fit import Eq8Subgradient

            groups = [{"params": [self.loss.theta], "epsilon": self.loss.epsilon}]
            rest = [p for p in self.feature_map.parameters() if p.requires_grad]
            if rest:
                groups.append({"params": rest, "epsilon": None})
            return Eq8Subgradient(groups, lr=self.hparams.lr, steps_per_call=self.hparams.subgradient_steps)
        return torch.optim.Adam(
            [
                {"params": [self.loss.theta]},
                {"params": list(self.feature_map.parameters()), "weight_decay": self.hparams.weight_decay},
            ],
            lr=self.hparams.lr,
        )

    def current_diagnostics_residual(self) -> float | None:
        """The relative Eq. (7) residual of theta on the cached counts (cheap: no LP); None without them."""
        cache = self._counts_cache
        if cache is None:
            d = self.current_diagnostics() if getattr(self, "_last_batch", None) is not None else None
            return None if d is None else d.optimality_residual
        inputs = cache[1]
        fe, fs, lw = inputs[keys.EXPERT_COUNTS], inputs[keys.SAMPLE_COUNTS], inputs.get(keys.LOG_WEIGHTS, None)
        return optimality_residual(self.theta.detach(), fe, fs, lw, self.loss.epsilon.detach(), l2=float(self.loss.l2),
                                   relative=True)

    def on_save_checkpoint(self, checkpoint: dict[str, Any]) -> None:
        """Record the class paths the checkpoint needs (checked against trusted modules on load), the held-out
        selection table and the last fit's diagnostics (plain values: loadable with ``weights_only=True``)."""
        checkpoint[CLASS_PATHS_KEY] = feature_class_paths(self.hparams.features)
        checkpoint[SELECTION_KEY] = self.selection
        diag = self.fit_diagnostics
        if diag is None and self._counts_cache is not None:  # a checkpoint written during the fit
            diag = self.current_diagnostics(hull_test=False)
        checkpoint[DIAGNOSTICS_KEY] = None if diag is None else diag.as_dict()

    def on_load_checkpoint(self, checkpoint: dict[str, Any]) -> None:
        """A resumed fit (``--ckpt_path``) refuses a state with NaN / inf tensors before loading it, then restores
        the selection (and with it the chosen l2; epsilon is in the state dict)."""
        validation.check_state_finite(checkpoint.get("state_dict"), where="--ckpt_path checkpoint")
        _restore_selection(self, checkpoint)

    @classmethod
    def load_from_checkpoint(  # type: ignore[override]
        cls, checkpoint_path: str | Path, map_location: Any = "cpu", trusted_modules: list[str] | None = None, **kwargs: Any
    ) -> REIRLModule:
        """Rebuild the module (feature map, theta) from a checkpoint, loading with ``weights_only=True``.

        Args:
            checkpoint_path: a local file.
            map_location: as in ``torch.load``.
            trusted_modules: extra modules whose feature classes the checkpoint may name (``reirl_torch``
                is always trusted; ``REIRL_TRUSTED_MODULES=my_pkg,other`` adds more). The list saved in
                the checkpoint is never used: a file cannot trust itself.

        Raises:
            ValueError: naming the file when it is missing, corrupt, truncated, not a reirl_torch checkpoint,
                or when it needs a class from an untrusted module (nothing is imported then).
        """
        return load_reirl_checkpoint(checkpoint_path, map_location=map_location, trusted_modules=trusted_modules, **kwargs)


CLASS_PATHS_KEY = "reirl_class_paths"
SELECTION_KEY = "reirl_selection"
DIAGNOSTICS_KEY = "reirl_fit_diagnostics"


def _restore_selection(module: REIRLModule, checkpoint: dict[str, Any]) -> None:
    table = checkpoint.get(SELECTION_KEY)
    if table is None:
        return
    if not isinstance(table, dict) or not isinstance(table.get("choice"), dict) or "l2" not in table["choice"]:
        raise ValueError(f"checkpoint: {SELECTION_KEY!r} must be the selection table of regularization='auto' "
                         "(a dict with a 'choice' holding 'l2'); the file is damaged: refit.")
    module.selection = table
    module.loss.l2 = validation.check_l2(table["choice"]["l2"], "selection l2")


from reirl_torch.trust import TRUSTED_ENV_VAR  # noqa: E402  (one spelling: reirl_torch.trust)


def loader_trusted_modules(trusted_modules: list[str] | None = None) -> list[str]:
    """``reirl_torch`` + ``trusted_modules`` + ``--trust`` of the running command + ``REIRL_TRUSTED_MODULES``
    (:func:`reirl_torch.trust.trusted_modules`)."""
    from reirl_torch.trust import trusted_modules as _trusted

    return list(_trusted(trusted_modules))


def load_reirl_checkpoint(
    path: str | Path, map_location: Any = "cpu", trusted_modules: list[str] | None = None, **overrides: Any
) -> REIRLModule:
    """Load a ``REIRLModule`` checkpoint safely; nothing in it is executed or imported before it is checked.

    Order: refuse URLs (only local files), check every zip record's CRC-32 (corrupt/truncated files),
    ``torch.load(weights_only=True)``, check the class paths it needs (recorded ones and those of its feature
    spec) against :func:`loader_trusted_modules` (the loader's list, never one saved in the file), check the
    hyperparameters by the constructors' rules (:func:`reirl_torch.validation.check_hparams`, class paths
    without importing), check theta/epsilon (finite, shape), then build the module.

    Raises:
        ValueError: naming the file and what is wrong with it (for an untrusted module: how to trust it).
    """
    from reirl_torch.checkpoints import read_checkpoint

    ckpt = read_checkpoint(path, map_location=map_location)
    where = f"checkpoint {path}: "
    if "state_dict" not in ckpt or "hyper_parameters" not in ckpt:
        raise ValueError(f"{where}not a Lightning checkpoint (no 'state_dict'/'hyper_parameters').")
    state = ckpt["state_dict"]
    if not isinstance(state, dict) or not isinstance(state.get("loss.theta"), torch.Tensor):
        raise ValueError(f"{where}not a REIRLModule checkpoint (no 'loss.theta' tensor in its state_dict).")
    raw = ckpt["hyper_parameters"]
    if not isinstance(raw, dict):
        raise ValueError(f"{where}hyper_parameters must be a dict, got {type(raw).__name__}.")
    hp = {k: v for k, v in raw.items() if not (isinstance(k, str) and k.startswith("_"))}
    hp.update(overrides)
    trusted = loader_trusted_modules(trusted_modules)
    recorded = ckpt.get(CLASS_PATHS_KEY) or []
    if not isinstance(recorded, list):
        raise ValueError(f"{where}{CLASS_PATHS_KEY!r} must be a list of class paths, got {type(recorded).__name__}.")
    check_trusted([*recorded, *feature_class_paths(hp.get("features"))], trusted, where=f"checkpoint {path}")
    hp["trusted_modules"] = trusted  # the loader's list, never the file's
    hp = validation.check_hparams(hp, REIRLModule.__init__, where=where, trusted=tuple(trusted))
    theta = state["loss.theta"]
    try:
        validation.check_theta(theta, "theta (loss.theta)")
    except (TypeError, ValueError) as e:
        raise ValueError(f"{where}{e} The file is damaged or was written by a diverged fit; refit.") from None
    limit = hp.get("max_theta_norm", inspect.signature(REIRLModule.__init__).parameters["max_theta_norm"].default)
    norm = float(theta.detach().double().norm())
    if limit is not None and not norm <= float(limit):  # a fit stops (UnboundedDualError) before |theta| gets here
        raise ValueError(f"{where}|theta| = {norm:g} exceeds the module's max_theta_norm = {float(limit):g}, which no "
                         "fit of it can produce: the dual was unbounded or the file was edited; refit.")
    validation.check_state_finite(state, where=f"checkpoint {path}")  # feature tables, weights
    eps = state.get("loss.epsilon")
    if isinstance(eps, torch.Tensor):
        if eps.ndim == 0:  # files written before epsilon was stored as [k]
            state = {**state, "loss.epsilon": eps.expand(theta.shape).clone()}
        try:
            validation.check_epsilon(state["loss.epsilon"], "epsilon (loss.epsilon)", k=theta.shape[0])
        except (TypeError, ValueError) as e:
            raise ValueError(f"{where}{e}") from None
    try:
        module = REIRLModule(**hp)
        module.load_state_dict(state)
    except (TypeError, RuntimeError, ValueError, KeyError) as e:
        raise ValueError(f"{where}does not match REIRLModule({hp}): {e}") from None
    try:
        _restore_selection(module, ckpt)
    except ValueError as e:
        raise ValueError(f"{where}{e}") from None
    diag = ckpt.get(DIAGNOSTICS_KEY)
    if isinstance(diag, dict):
        fields = {k: diag[k] for k in FitDiagnostics.__dataclass_fields__ if k in diag}
        if len(fields) == len(FitDiagnostics.__dataclass_fields__):
            module.fit_diagnostics = FitDiagnostics(**fields)
    module.eval()
    return module


class AtomicCheckpointIO(TorchCheckpointIO):
    """Lightning ``CheckpointIO`` writing through :func:`reirl_torch.checkpoints.atomic_save` (temp file in
    the checkpoint's own directory + fsync + ``os.replace``) and reading through
    :func:`reirl_torch.checkpoints.read_checkpoint` (local only, CRC-checked, ``weights_only=True``).

    :class:`REIRLModule` installs it on its trainer's strategy in ``setup`` when the strategy uses
    Lightning's default writer.
    """

    def save_checkpoint(self, checkpoint: dict[str, Any], path: Any, storage_options: Any | None = None) -> None:
        from reirl_torch.checkpoints import atomic_save

        atomic_save(checkpoint, path)

    def load_checkpoint(self, path: Any, map_location: Any | None = None, weights_only: bool | None = None) -> dict[str, Any]:
        from reirl_torch.checkpoints import read_checkpoint

        return read_checkpoint(path, map_location=map_location or "cpu")


def fit_reward(
    module: REIRLModule,
    datamodule: REIRLDataModule,
    *,
    max_epochs: int = 20,
    seed: int = 0,
    default_root_dir: str | Path | None = None,
    quiet: bool = True,
    **trainer_kwargs: Any,
) -> REIRLModule:
    """Fit ``module`` on ``datamodule`` with a plain ``Trainer`` (no logger/checkpoints when ``quiet``).

    A convenience for scripts and benchmarks; ``reirl fit`` (LightningCLI) is the configurable path.
    ``trainer_kwargs`` override the Trainer's settings, e.g. ``strategy="ddp", devices=2`` (see the
    README's "Scaling" section).

    Example:
        >>> dm = REIRLDataModule(env="gridworld", env_kwargs={"size": 5}, num_demos=3, num_samples=8,
        ...                      demo_horizon=8, num_envs=8)
        >>> fit_reward(REIRLModule(env="gridworld", env_kwargs={"size": 5}, l2=1.0), dm, max_epochs=1).theta.shape
        torch.Size([3])
    """
    from reirl_torch.seeding import derive

    L.seed_everything(derive(seed), verbose=False)
    settings: dict[str, Any] = dict(
        max_epochs=max_epochs,
        logger=not quiet,
        enable_checkpointing=not quiet,
        enable_progress_bar=not quiet,
        enable_model_summary=not quiet,
        deterministic=True,
        accelerator="cpu",
        devices=1,
        default_root_dir=default_root_dir,
    )
    trainer = L.Trainer(**{**settings, **trainer_kwargs})
    trainer.fit(module, datamodule=datamodule)
    return module
