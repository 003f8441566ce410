"""The Lightning data adapter: :class:`REIRLDataModule` (demonstrations, sampled trajectories, their
importance weights, adaptive rounds) for any TorchRL env.

Part of the Lightning adapters (:mod:`reirl_torch.lightning` re-exports every name); the sampling itself is
:mod:`reirl_torch.collection`, the weights' baseline and mixtures :mod:`reirl_torch.adaptive`.

Example:
    >>> dm = REIRLDataModule(env="gridworld", env_kwargs={"size": 5}, num_demos=4, num_samples=16,
    ...                      demo_horizon=10, sample_horizon=10, num_envs=8)
    >>> dm.setup("fit"); tuple(dm.batch()["sampled"].batch_size)
    (16, 10)
"""

from __future__ import annotations

import functools
import warnings
from typing import Any

import lightning.pytorch as L
import torch
from tensordict import TensorDict
from torch.utils.data import DataLoader

from reirl_torch import keys
from reirl_torch.data import Trajectories
from reirl_torch import envs as _envs
from reirl_torch.envs import make as make_env
from reirl_torch.objectives.distributed import default_num_shards, shard_bounds, shard_seed, shards_of_rank, world
from reirl_torch import validation
from reirl_torch.samplers import EnvSampler, TrajectoryWeights, sampler_for
from reirl_torch.seeding import global_seed

__all__ = ["REIRLDataModule", "env_model"]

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


_global_seed = global_seed  # the one definition lives in reirl_torch.seeding


@functools.lru_cache(maxsize=8)
def _env_model_cached(env: str, frozen_kwargs: tuple) -> Any:
    if env.startswith(_envs.GYM_PREFIX):
        return None
    from reirl_torch.envs import TabularEnv, _resolve

    factory = _resolve(env)[0]
    if isinstance(factory, type) and not issubclass(factory, TabularEnv):
        return None  # e.g. ball_in_cup (a MujocoEnv): no exact model, and nothing is built
    return getattr(make_env(env, batch_size=[1], **dict(frozen_kwargs)), "model", None)


def env_model(env: str, env_kwargs: dict | None = None) -> Any:
    """The exact model (``env.model``, a ``TabularModel``) of a registered env (None for envs without one)."""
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

    Everything that differs between envs is asked of the env's sampler (:mod:`reirl_torch.samplers`, chosen
    from the env's exact model ``env.model`` when it has one): the uniform policy, the exact expert, how
    trajectories are collected, and how the importance weights are kept.

    * **Demonstrations**: ``demos_path`` (a ``Trajectories.save`` file or a tensordict memmap folder), else
      the env's exact expert (an env with an exact model: value iteration on the true reward), else the
      expert policy registered with ``reirl_torch.envs.register(..., expert=...)``.
    * **Samples**: ``num_samples`` trajectories collected under the sampling policy pi (default: uniform
      over the action spec), or read from ``samples_path`` (they must hold ``keys.SAMPLING_LOG_PROB``). On
      envs that terminate early the trajectories are whole episodes of at most ``sample_horizon`` steps,
      padded and masked.
    * **Baseline U** of Eq. (2): ``None``/``"uniform"``: the uniform density over a bounded action spec
      (discrete: ``ln U = -ln A``; a box: ``-sum_i ln(high_i - low_i)``; unbounded actions raise and ask for
      U); ``"sampling"``: U = the first round's pi, so that round 0's weights are exactly 1 (the learned
      reward then reweights trajectories relative to pi); ``"mixture"``: U = the mixture of every kept
      round's samplers, ``sum_m (N_m/N) pi_m``, so that every weight is exactly 1 in every round and every
      segment (P(tau | theta) ∝ mix(tau) exp(theta . f): the reward is relative to the samplers, and the
      reference moves with each round: iterated RE-IRL whose trust region is the sampled mixture; one round
      is ``"sampling"``); or a module with ``log_prob(observation, action)`` / ``log_prob_td(td)``.
    * **Weights** ``ln w(tau) = ln U(tau) - ln sum_m (N_m / N) pi_m(tau)`` from the per-step log-probs the
      collector recorded (one round: ``sum_t ln U - ln pi``).

    With ``resample_every > 0`` (adaptive sampling, beyond the paper) :class:`REIRLModule` adds rounds of
    trajectories from a policy for its current reward: with the exact model's weights the policy with the
    action conditionals of P(tau | theta) (``reirl_torch.adaptive``); elsewhere PPO on the current reward
    (``reirl_torch.adaptive.model_free_round``). Every round is kept and weighted as a mixture; the
    per-round log-probabilities of every stored trajectory are part of the state (checkpoints), so a
    resumed fit restores the rounds exactly.

    Args:
        env: registered env name ("racetrack", "gridworld", ...) or ``"gym:<gymnasium id>"``.
        env_kwargs: env kwargs (e.g. ``{"size": 50, "reward_seed": 0}``).
        num_demos: expert demonstrations (default: the paper's 10; with ``demos_path``: every one in the file,
            or this many of them drawn without replacement by the data seed).
        demo_horizon: their length (default: the paper's protocol for the paper's envs, the file's horizon
            with ``demos_path``).
        demos_path: load demonstrations from a file written by ``Trajectories.save`` (or a shipped one,
            ``package://reirl_torch/data/<file>``), or a local Minari dataset ``minari:<dataset_id>``, instead.
        num_samples: N sampled trajectories for the importance-sampled ln Z.
        sample_horizon: their (longest) length (default = demo_horizon).
        num_envs: batched envs per collector worker.
        num_workers: collector processes per rank (TorchRL's ``MultiSyncCollector`` when > 1; envs with an exact model).
        num_shards: every collection of N trajectories is drawn in this many fixed chunks (shards), chunk i
            with its own seed ``shard_seed(seed + 1, i)``; under a multi-process Trainer
            (``strategy="ddp"``) each rank collects and holds only a contiguous block of the chunks, and the
            dual is combined over ranks (``reirl_torch.objectives.distributed``). Default:
            ``min(N, DEFAULT_NUM_SHARDS)`` = ``min(N, 4)``, fixed by the recipe, never by the number of
            processes, so 1 process and any number of ranks up to the chunks hold the same trajectories
            and give the same fit.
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
        horizon_handling: ``"pad"`` (default, every shipped number): episodes that end early are padded
            and masked; ``"absorbing"``: they move to an absorbing state for the rest of the fixed horizon
            (``max`` of the demonstrations' and the samples' T; :data:`reirl_torch.data.HORIZON_HANDLING`).
            The model's feature map must then know absorbing steps
            (``reirl_torch.features.AbsorbingFeatures``). The weights are unchanged: absorbing steps take no action.
        segment_length: when set, L: the dual's trajectories are the L-step segments of every demonstration
            and every sample (``Trajectories.segments``; L divides the horizon), each weighted by the
            ``ln U/pi`` of its own L steps. Needs ``resample_every = 0`` (one sampling round: its per-step
            log-probabilities give each segment's exact weight; a mixture of rounds is weighted per
            trajectory here), or ``baseline="mixture"`` (every weight is 1, so segments of any round are exact).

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
        horizon_handling: str = "pad",
        segment_length: int | None = None,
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
        from reirl_torch.data import check_horizon_handling

        check_horizon_handling(horizon_handling, "REIRLDataModule")
        if segment_length is not None:
            if int(segment_length) < 1:
                raise ValueError(f"segment_length must be >= 1 (steps per segment) or None, got {segment_length}.")
            if resample_every and baseline != "mixture":
                raise ValueError(f"segment_length={segment_length} needs resample_every=0 or baseline='mixture': the "
                                 "weights of a mixture of adaptive rounds are kept per trajectory, not per step, so they "
                                 "cannot be cut into segments (with U = the rounds' mixture every weight is 1).")
        self.horizon_handling = horizon_handling
        self.segment_length = None if segment_length is None else int(segment_length)
        from reirl_torch.protocol import PAPER_PROTOCOL

        proto = PAPER_PROTOCOL.get(env, {})
        self._given_demo_horizon = demo_horizon  # what a demonstrations file must match (not the protocol's default)
        self.demo_horizon = demo_horizon or proto.get("demo_horizon")
        if self.demo_horizon is None and demos_path is None:
            raise ValueError(
                f"demo_horizon is required for env {env!r} (no paper protocol default): the length of the expert's "
                "episodes (e.g. demo_horizon: 200), or give demos_path."
            )
        self.sample_horizon = sample_horizon or self.demo_horizon
        hs = {"sample_horizon": self.sample_horizon, "demo_horizon": self.demo_horizon}
        if horizon_handling == "absorbing":  # every trajectory is completed to the longest horizon, then cut
            hs = {"the longest horizon": max(hs.values())} if None not in hs.values() else {}
        for name, horizon in hs.items():
            _check_segments(self.segment_length, horizon, name)  # before any sample is collected
        for count, horizon, name in ((None if demos_path else num_demos or 10, self.demo_horizon, "num_demos/demo_horizon"),
                                     (num_samples, self.sample_horizon, "num_samples/sample_horizon"),
                                     (self.resample_size if resample_every else None, self.sample_horizon, "resample_size")):
            validation.check_trajectory_budget(count, horizon, name)  # horizons of the protocol included: before any work
        self.expert: Trajectories | None = None
        self.sampled: list[Trajectories] = []
        self.sampling_log_tables: list[torch.Tensor] = []  # exact-model rounds: ln pi_m(a|s), [S, A] / [H, S, A]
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
    def sampler(self) -> EnvSampler:
        """The env's sampler (:func:`reirl_torch.samplers.sampler_for`): its uniform policy, expert and collection."""
        if getattr(self, "_sampler", None) is None:
            self._sampler = sampler_for(self.model, self.env, self.probe_env)
        return self._sampler

    @property
    def weights(self) -> Any:
        """How the importance weights are kept: per trajectory and round (:class:`~reirl_torch.samplers.TrajectoryWeights`),
        or the exact model's tables (:class:`~reirl_torch.samplers.ModelWeights`); the env's sampler decides."""
        if getattr(self, "_weights", None) is None:
            self._weights = self.sampler.weights(self.sampling_policy_spec, self.baseline_spec, self.samples_path)
        return self._weights

    @property
    def model_free(self) -> bool:
        """True when weights are tracked per trajectory and round (any env, any pi / U)."""
        return isinstance(self.weights, TrajectoryWeights)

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
                self._pi0 = self.sampler.uniform_policy("sampling_policy")
            else:
                self._pi0 = self._build(self.sampling_policy_spec, "sampling_policy")
        return self._pi0

    def baseline(self) -> Any:
        """U of Eq. (2); ``None`` means U = the first round's pi (``baseline="sampling"``) or the rounds' mixture
        (``baseline="mixture"``), which the weights handle without a module."""
        if self._baseline is None and self.baseline_spec not in ("sampling", "mixture"):
            if self.baseline_spec in (None, "uniform"):
                self._baseline = self.sampler.uniform_policy("baseline")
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
        self._check_memory()
        self.expert = self._demonstrations(seed)
        if self.demo_horizon is None:
            self.demo_horizon = self.expert.horizon
            self.sample_horizon = self.sample_horizon or self.demo_horizon
        self.weights.first_round(self, seed)

    def check_loaded(self, traj: Trajectories, where: str, horizon: int | None = None, horizon_name: str = "demo_horizon") -> Trajectories:
        """Trajectories read from a file are trajectories of this env: every real step's action within its
        action spec (:func:`~reirl_torch.validation.check_recorded_actions`), and ``horizon`` steps when the
        user gave ``horizon`` (a file of 40-step demonstrations is not fitted against 50-step samples)."""
        validation.check_recorded_actions(self.probe_env().action_spec, traj.td.get(keys.ACTION, None), traj.mask,
                                          f"{where} (env {self.env!r})")
        if self.horizon_handling != "absorbing":
            _check_segments(self.segment_length, traj.horizon, f"the horizon of {where}")
        if horizon is not None and traj.horizon != horizon:
            raise validation.UserError(
                f"{where} holds {traj.horizon}-step trajectories, but {horizon_name} is {horizon}; give "
                f"{horizon_name}: {traj.horizon} (or leave it out to use the file's), or a file of {horizon}-step ones.")
        return traj

    def _check_memory(self) -> None:
        """The trajectories to collect, at what one step of this env records (its specs, the step and its ``next``),
        must fit the free memory: refused with the figures before anything is collected."""
        step = sum(leaf.shape[len(spec.shape):].numel() * leaf.dtype.itemsize
                   for spec in (self.probe_env().full_observation_spec, self.probe_env().full_action_spec,
                                self.probe_env().full_reward_spec, self.probe_env().full_done_spec)
                   for leaf in spec.values(True, True))
        collected = (((None if self.demos_path else self.num_demos or 10), self.demo_horizon, "num_demos/demo_horizon"),
                     (None if self.samples_path else self.num_samples, self.sample_horizon, "num_samples/sample_horizon"))
        for count, horizon, name in collected:
            validation.check_trajectory_budget(count, horizon, name, bytes_per_step=2 * step + 1)  # + the mask

    def _demonstrations(self, seed: int) -> Trajectories:
        if self.demos_path:
            from reirl_torch.demo_files import load_demonstrations_from

            demos = self.check_loaded(load_demonstrations_from(self.demos_path), f"demos_path {self.demos_path}",
                                      self._given_demo_horizon, "demo_horizon")
            return _subsample_demos(demos, self.num_demos, seed, self.demos_path)
        num_demos = 10 if self.num_demos is None else self.num_demos  # the paper's 10
        exact = self.sampler.expert_demonstrations(num_demos, self.demo_horizon, seed)
        if exact is not None:
            return exact
        if _envs.has_expert(self.env):
            return self.collect(_envs.make_expert(self.env, **self.env_kwargs), num_demos, seed, self.demo_horizon, baseline=None)
        raise ValueError(
            f"env {self.env!r} has no exact expert and no registered one: give the demonstrations in a file "
            "(demos_path=..., written by Trajectories.save, or a tensordict memmap folder)."
        )

    def collect(self, policy: Any, num: int, seed: int, horizon: int | None = None, baseline: Any = "default") -> Trajectories:
        """``num`` trajectories under ``policy`` (with ln U recorded unless ``baseline=None``)."""
        horizon = horizon or self.sample_horizon
        if baseline == "default":
            baseline = self.baseline()
        return self.sampler.collect(self.env_fn(min(self.num_envs, num)), policy, num, horizon, baseline=baseline,
                                    seed=seed, num_workers=self.num_workers)

    def num_chunks(self, num: int) -> int:
        """The chunks of a collection of ``num`` trajectories: ``num_shards``, else ``min(num, 4)``."""
        return self.num_shards or default_num_shards(num)

    def _collect_shards(self, policy: Any, num: int, seed: int) -> Trajectories:
        """This rank's shards of ``num`` trajectories (shard i seeded ``shard_seed(seed, i)``, as :meth:`add_samples`)."""
        rank, world_size = self.rank_world()
        num_shards = self.num_chunks(num)
        if num_shards == 1 and world_size == 1:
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
        num_shards = self.num_chunks(num)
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
        if self.baseline_spec == "mixture":  # U = the rounds' mixture: ln w = 0 by definition (mixture_log_weights)
            log_u = own
        elif self.baseline_spec == "sampling":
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

    def adaptive_round(self, module: Any) -> None:
        """Add one adaptive round of samples for ``module``'s current reward, as the weights say: with the exact
        model's weights the exact P(tau | theta) policy (:func:`reirl_torch.adaptive.exact_model_round`),
        else a trained policy (:func:`reirl_torch.adaptive.model_free_round`)."""
        self.weights.adaptive_round(module, self)

    def round_sizes(self) -> list[int]:
        return [len(t) for t in self.sampled]

    def mixture_log_weights(self) -> torch.Tensor:
        """``[N]`` ln U(tau) - ln sum_m (N_m/N) pi_m(tau) over all kept rounds (the weights' own bookkeeping);
        exactly 0 with ``baseline="mixture"`` (U is that mixture)."""
        if self.baseline_spec == "mixture":
            return torch.zeros(sum(self.round_sizes()), dtype=torch.float64)
        return self.weights.log_weights(self)

    def dual_view(self, traj: Trajectories, *, return_source: bool = False) -> Trajectories | tuple[Trajectories, torch.Tensor]:
        """``traj`` as the dual sees it: with ``horizon_handling="absorbing"`` completed by absorbing steps to the
        fixed horizon (the longest of the demonstrations' and the samples'), with ``segment_length`` cut into
        segments (one round, checked in ``__init__``: each segment is weighted by its own steps).
        ``return_source=True`` also returns the index in ``traj`` of each row's episode (``arange`` without
        segments), so that rules which hold data out can hold out whole episodes."""
        if self.horizon_handling == "absorbing":
            H = max([self.expert.horizon if self.expert is not None else 0, *(t.horizon for t in self.sampled), traj.horizon])
            traj = traj.to_absorbing(H)
        if self.segment_length:
            traj, source = traj.segments(self.segment_length, return_source=True)
        else:
            source = torch.arange(len(traj))
        return (traj, source) if return_source else traj

    def batch(self) -> TensorDict:
        if self._batch is None:
            expert, sampled = self.dual_view(self.expert), self.dual_view(Trajectories.cat(self.sampled))
            content = {keys.EXPERT: expert.td, keys.SAMPLED: sampled.td}
            if self.baseline_spec == "mixture":  # every trajectory and every segment: ln w = 0
                content[keys.LOG_WEIGHTS] = torch.zeros(len(sampled), dtype=torch.get_default_dtype())
            elif (len(self.sampled) > 1 or self.weights.always_weighted) and not self.segment_length:
                content[keys.LOG_WEIGHTS] = self.mixture_log_weights().to(torch.get_default_dtype())
            self._batch = TensorDict(content, [])
        return self._batch

    def train_dataloader(self) -> DataLoader:
        return DataLoader([0], batch_size=1, collate_fn=lambda _: self.batch(), num_workers=0)

    def state_dict(self) -> dict:
        """The adaptively added rounds are part of the fit's state: a resumed fit must see them.

        Stored as plain tensors (checkpoints load with ``weights_only=True``): the trajectories of every
        round after the first (regenerated from the seed), the exact-model rounds' log-policy tables, and
        with per-trajectory weights the ``[M, N]`` ln pi_m(tau_j) table, ln U(tau_j) and each round policy's
        plain state (e.g. its config and weights).
        """
        out = {
            "rounds": [t.td.to_dict() for t in self.sampled[1:]],
            "batch_sizes": [list(t.td.batch_size) for t in self.sampled[1:]],
            "log_tables": self.sampling_log_tables[1:],
        }
        out.update(self.weights.state_dict(self))
        return out

    def load_state_dict(self, state: dict) -> None:
        if self.expert is None:
            self.setup("fit")
        del self.sampled[1:], self.sampling_log_tables[1:], self.round_policies[1:], self.round_states[1:]
        for data, size in zip(state.get("rounds", []), state.get("batch_sizes", [])):
            self.sampled.append(Trajectories(TensorDict.from_dict(data, batch_size=size), validate=False))
        self.sampling_log_tables.extend(state.get("log_tables", []))  # exact-model rounds (else empty)
        self.weights.load_state_dict(self, state)
        self._batch = None


def _check_segments(length: int | None, horizon: int | None, name: str) -> None:
    """``segment_length`` must divide each horizon it cuts (:meth:`Trajectories.segments`), checked up front."""
    if length is not None and horizon is not None and int(horizon) % int(length):
        raise ValueError(f"segment_length={length} does not divide {name} = {horizon}; choose a divisor of {horizon} "
                         f"(e.g. {max(d for d in range(1, int(length) + 1) if int(horizon) % d == 0)}) or segment_length: null.")
