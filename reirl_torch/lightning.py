"""Lightning adapter: ``REIRLDataModule`` and ``REIRLModule`` (the only module that imports Lightning).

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
import math
import os
from pathlib import Path
from typing import Any

import lightning.pytorch as L
import torch
from lightning.fabric.plugins.io.torch_io import TorchCheckpointIO
from tensordict import TensorDict
from torch.utils.data import DataLoader

from reirl_torch import keys
from reirl_torch.data import Trajectories
from reirl_torch.envs import make as make_env
from reirl_torch.features import LinearReward
from reirl_torch.features.factory import build_feature_map
from reirl_torch.objectives import REIRLLoss, hoeffding_epsilon
from reirl_torch.objectives.distributed import global_mean, shard_bounds, shard_seed, shards_of_rank, world
from reirl_torch import validation

__all__ = ["REIRLDataModule", "REIRLModule", "load_reirl_checkpoint", "fit_reward", "AtomicCheckpointIO"]


def _global_seed(seed: int | None) -> int:
    """Seeds live in one place: ``seed_everything`` (``PL_GLOBAL_SEED``) unless given explicitly."""
    if seed is not None:
        return int(seed)
    return int(os.environ.get("PL_GLOBAL_SEED", 0))


@functools.lru_cache(maxsize=8)
def _env_model_cached(env: str, frozen_kwargs: tuple) -> Any:
    from reirl_torch.envs import _REGISTRY, TabularEnv

    factory = _REGISTRY.get(env, (None,))[0]
    if isinstance(factory, type) and not issubclass(factory, TabularEnv):
        return None  # e.g. ball_in_cup (a MujocoEnv): no tabular model, and nothing is built
    return getattr(make_env(env, batch_size=[1], **dict(frozen_kwargs)), "model", None)


def env_model(env: str, env_kwargs: dict | None = None) -> Any:
    """The exact ``TabularModel`` of a registered env (None for envs without one)."""
    return _env_model_cached(env, tuple(sorted((env_kwargs or {}).items())))


class REIRLDataModule(L.LightningDataModule):
    """Expert demonstrations and trajectories sampled under a policy pi, as one full batch.

    The collector runs in ``setup`` (outside the DataLoader); every epoch yields the same batch
    ``TensorDict(expert=[M, T], sampled=[N, T], log_weights=[N])``. With ``resample_every > 0``
    (adaptive sampling, beyond the paper) :class:`REIRLModule` asks for new trajectories from the
    policy that generates P(tau | theta) of its current reward exactly (``reirl_torch.adaptive``, needs
    the tabular model); all batches are kept and weighted as a mixture of every sampling policy used:
    ``w = U(tau) / sum_m (N_m / N) pi_m(tau)``.

    Args:
        env: registered env name (tabular envs: "racetrack", "gridworld").
        env_kwargs: env kwargs (e.g. ``{"size": 50, "reward_seed": 0}``).
        num_demos: expert demonstrations (paper: 10).
        demo_horizon: their length (default: the paper's protocol for the env).
        demos_path: load demonstrations from a file written by ``Trajectories.save`` instead.
        num_samples: N sampled trajectories for the importance-sampled ln Z.
        sample_horizon: their length (default = demo_horizon).
        num_envs: batched envs per collector worker.
        num_workers: collector processes per rank (TorchRL's ``MultiSyncCollector`` when > 1).
        num_shards: the sampled trajectories are this many shards, shard i collected with its own seed
            ``shard_seed(seed + 1, i)``; under a multi-process Trainer (``strategy="ddp"``) each rank
            collects and holds only its ``num_shards / world_size`` shards, and the dual is combined
            over ranks (``reirl_torch.objectives.distributed``). Default: the number of processes. The
            same ``num_shards`` gives the same data, hence the same fit, on any number of processes.
        seed: data seed; default: the ``seed_everything`` seed.
        resample_every: epochs between adaptive re-sampling rounds (0 = off, the paper's setting).
        resample_size: trajectories per round (default num_samples).
    """

    def __init__(
        self,
        env: str = "racetrack",
        env_kwargs: dict | None = None,
        num_demos: int = 10,
        demo_horizon: int | None = None,
        demos_path: str | None = None,
        num_samples: int = 100,
        sample_horizon: int | None = None,
        num_envs: int = 64,
        num_workers: int = 1,
        seed: int | None = None,
        resample_every: int = 0,
        resample_size: int | None = None,
        num_shards: int | None = None,
    ) -> None:
        validation.check_hparams({k: v for k, v in locals().items() if k not in ("self", "__class__")}, type(self).__init__)
        super().__init__()
        self.save_hyperparameters()
        if num_shards is not None and (num_shards < 1 or num_shards > num_samples):
            raise ValueError(f"num_shards must be in [1, num_samples={num_samples}], got {num_shards}.")
        self.num_shards = num_shards
        self.env = env
        self.env_kwargs = dict(env_kwargs or {})
        self.num_demos = num_demos
        self.demos_path = demos_path
        self.num_samples = num_samples
        self.num_envs = num_envs
        self.num_workers = num_workers
        self.seed = seed
        self.resample_every = resample_every
        self.resample_size = resample_size or num_samples
        from reirl_torch.protocol import PAPER_PROTOCOL

        proto = PAPER_PROTOCOL.get(env, {})
        self.demo_horizon = demo_horizon or proto.get("demo_horizon")
        if self.demo_horizon is None:
            raise ValueError(f"demo_horizon is required for env {env!r} (no paper protocol default).")
        self.sample_horizon = sample_horizon or self.demo_horizon
        self.expert: Trajectories | None = None
        self.sampled: list[Trajectories] = []
        self.sampling_log_tables: list[torch.Tensor] = []  # ln pi_m(a|s), [S, A] per round
        self._batch: TensorDict | None = None

    # ------------------------------------------------------------------ data
    @property
    def model(self):
        return env_model(self.env, self.env_kwargs)

    def rank_world(self) -> tuple[int, int]:
        """``(global_rank, world_size)`` of the attached Trainer (else of ``torch.distributed``; else (0, 1))."""
        trainer = getattr(self, "trainer", None)
        if trainer is not None:
            return int(trainer.global_rank), int(trainer.world_size)
        return world()

    def env_fn(self, batch: int):
        return functools.partial(make_env, self.env, batch_size=[batch], **self.env_kwargs)

    def setup(self, stage: str | None = None) -> None:
        if self.expert is not None:
            return
        seed = _global_seed(self.seed)
        from reirl_torch.policies import UniformPolicy

        if self.demos_path:
            self.expert = Trajectories.load(self.demos_path)
        else:
            from reirl_torch.protocol import expert_demonstrations

            self.expert = expert_demonstrations(self.model, num_demos=self.num_demos, horizon=self.demo_horizon, seed=seed)
        A = self.model.num_actions
        uniform = torch.full((self.model.num_states, A), -math.log(A))
        self.add_samples(UniformPolicy(A), uniform, self.num_samples, seed=seed + 1)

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

    def mixture_log_weights(self) -> torch.Tensor:
        """``[N]`` ln U(tau) - ln sum_m (N_m/N) pi_m(tau) over all kept batches (U uniform)."""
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
            if len(self.sampled) > 1:
                content[keys.LOG_WEIGHTS] = self.mixture_log_weights().to(torch.get_default_dtype())
            self._batch = TensorDict(content, [])
        return self._batch

    def train_dataloader(self) -> DataLoader:
        return DataLoader([0], batch_size=1, collate_fn=lambda _: self.batch(), num_workers=0)

    def state_dict(self) -> dict:
        """The adaptively added batches are part of the fit's state: a resumed fit must see them.

        Stored as plain tensors (checkpoints load with ``weights_only=True``); the first, uniform batch
        is regenerated from the seed.
        """
        return {
            "rounds": [t.td.to_dict() for t in self.sampled[1:]],
            "batch_sizes": [list(t.td.batch_size) for t in self.sampled[1:]],
            "log_tables": self.sampling_log_tables[1:],
        }

    def load_state_dict(self, state: dict) -> None:
        if self.expert is None:
            self.setup("fit")
        del self.sampled[1:], self.sampling_log_tables[1:]
        for data, size, table in zip(state.get("rounds", []), state.get("batch_sizes", []), state.get("log_tables", [])):
            self.sampled.append(Trajectories(TensorDict.from_dict(data, batch_size=size), validate=False))
            self.sampling_log_tables.append(table)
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
            ``subgradient_steps`` steps per epoch, so ``max_epochs * subgradient_steps`` in all).
        lr: learning rate (subgradient: the fixed step size).
        lbfgs_max_iter: inner iterations per L-BFGS step.
        weight_decay: L2 on the feature map's weights (Adam only).
        l2: ``l2/2 |theta|^2`` added to -g(theta) (not in the paper): keeps theta finite when the expert's
            counts lie outside the convex hull of the sampled counts, where the dual is unbounded.
        subgradient_steps: Eq. (8) steps per epoch (``optimizer="subgradient"`` only).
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
        l2: float = 0.0,
        subgradient_steps: int = 1,
    ) -> None:
        validation.check_hparams({k: v for k, v in locals().items() if k not in ("self", "__class__")}, type(self).__init__)
        super().__init__()
        self.save_hyperparameters()
        if int(subgradient_steps) < 1:
            raise ValueError(f"subgradient_steps must be >= 1, got {subgradient_steps}.")
        model = env_model(env, env_kwargs)
        validation.check_features_for_env(features, env, model)
        self.feature_map = build_feature_map(features, model)
        gamma = gamma if gamma is not None else (model.gamma if model is not None else 0.99)
        self.loss = REIRLLoss(self.feature_map, gamma=gamma, epsilon=epsilon)
        self._counts_cache: tuple[int, torch.Tensor, torch.Tensor] | None = None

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

    def on_fit_start(self) -> None:
        # under a multi-process strategy each rank holds a shard of the samples: the dual is combined
        # over ranks, every rank computes the same global loss, DDP averages the gradients (exact)
        self.loss.distributed = self.trainer.world_size > 1
        self._counts_cache = None
        dm = self.trainer.datamodule
        if self.hparams.hoeffding_delta is not None and dm is not None:
            expert = dm.expert
            with torch.no_grad():
                f = torch.cat([t.to(self.device).features(self.feature_map).flatten(0, 1) for t in (expert, Trajectories.cat(dm.sampled))])
            fmin, fmax = f.min(0).values, f.max(0).values
            if self.loss.distributed:  # the feature ranges over every rank's samples
                torch.distributed.all_reduce(fmin, op=torch.distributed.ReduceOp.MIN)
                torch.distributed.all_reduce(fmax, op=torch.distributed.ReduceOp.MAX)
            eps = hoeffding_epsilon(len(expert), self.hparams.hoeffding_delta, self.loss.gamma, expert.horizon, fmin, fmax)
            self.loss.epsilon.copy_(eps.to(self.loss.epsilon.dtype))

    def training_step(self, batch: TensorDict, batch_idx: int) -> torch.Tensor:
        out = self.loss(self._inputs(batch))
        loss = out["loss_dual"]
        if self.hparams.l2:
            loss = loss + 0.5 * self.hparams.l2 * (self.theta * self.theta).sum()
        self.log_dict(
            {
                "negative_dual": out["loss_dual"].detach(),
                "ess": out["ess"],
                "feature_gap": out["feature_gap"],
                "max_weight": out["max_weight"],
                "theta_norm": out["theta_norm"],
            },
            prog_bar=True,
            on_step=False,
            on_epoch=True,
            batch_size=1,
            sync_dist=self.loss.distributed,  # the values are already global: averaging keeps them
        )
        return loss

    def on_fit_end(self) -> None:
        self.loss.distributed = False  # a loss evaluated later on one rank must not wait for the others
        self._counts_cache = None

    def on_train_epoch_end(self) -> None:
        dm = self.trainer.datamodule
        if dm is None or not getattr(dm, "resample_every", 0):
            return
        if (self.current_epoch + 1) % dm.resample_every:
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

    @classmethod
    def load_from_checkpoint(cls, checkpoint_path: str | Path, map_location: Any = "cpu", **kwargs: Any) -> REIRLModule:  # type: ignore[override]
        """Rebuild the module (feature map, theta) from a checkpoint, loading with ``weights_only=True``.

        Raises:
            ValueError: naming the file when it is missing, corrupt, truncated or not a reirl_torch checkpoint.
        """
        return load_reirl_checkpoint(checkpoint_path, map_location=map_location, **kwargs)


def load_reirl_checkpoint(path: str | Path, map_location: Any = "cpu", **overrides: Any) -> REIRLModule:
    """Load a ``REIRLModule`` checkpoint safely; nothing in it is executed or imported before it is checked.

    Order: refuse URLs (only local files), check every zip record's CRC-32 (corrupt/truncated files),
    ``torch.load(weights_only=True)``, check the hyperparameters by the constructors' rules
    (:func:`reirl_torch.validation.check_hparams`, class paths without importing), check theta/epsilon
    (finite, shape), then build the module.

    Raises:
        ValueError: naming the file and what is wrong with it.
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
    hp = validation.check_hparams(hp, REIRLModule.__init__, where=where)
    theta = state["loss.theta"]
    try:
        validation.check_theta(theta, "theta (loss.theta)")
    except (TypeError, ValueError) as e:
        raise ValueError(f"{where}{e} The file is damaged or was written by a diverged fit; refit.") from None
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
    L.seed_everything(seed, verbose=False)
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
