"""The Lightning model adapter: :class:`REIRLModule` (theta and the feature map, fitted by the negative dual
of :class:`reirl_torch.objectives.REIRLLoss`) and its safe loader :func:`load_reirl_checkpoint`.

How theta is solved and judged on the data is :class:`~reirl_torch.lightning.theta_solve.ThetaSolve` (a
mixin of the module), the checks of a checkpoint before it is loaded :mod:`reirl_torch.lightning.loading`.

Part of the Lightning adapters (:mod:`reirl_torch.lightning` re-exports every name).

Example:
    >>> module = REIRLModule(env="gridworld", env_kwargs={"size": 5}, l2=1.0)
    >>> module.theta.shape
    torch.Size([3])
"""


from __future__ import annotations

import warnings
from pathlib import Path
from typing import Any

import lightning.pytorch as L
import torch
from lightning.fabric.plugins.io.torch_io import TorchCheckpointIO
from tensordict import TensorDict

from reirl_torch import keys, validation
from reirl_torch.data import Trajectories
from reirl_torch.features import LinearReward, MLPFeatures, StandardizedFeatures
from reirl_torch.features.factory import DEFAULT_TRUSTED_MODULES, build_feature_map, check_trusted, feature_class_paths
from reirl_torch.fit import DEFAULT_L2, ZERO_THETA_WARNING, warn_if_untrusted
from reirl_torch.lightning.checkpoint_io import CLASS_PATHS_KEY, DIAGNOSTICS_KEY, SELECTION_KEY, AtomicCheckpointIO, _restore_selection
from reirl_torch.lightning.datamodule import REIRLDataModule, env_model
from reirl_torch.lightning.loading import read_reirl_checkpoint
from reirl_torch.lightning.theta_solve import ThetaSolve, UnboundedDualError
from reirl_torch.objectives import REIRLLoss, hoeffding_epsilon, hoeffding_epsilon_of_counts, optimality_residual, theta_zero_is_optimal
from reirl_torch.objectives.diagnostics import RESIDUAL_TOL, FitDiagnostics
from reirl_torch.objectives.distributed import global_mean

__all__ = ["REIRLModule", "UnboundedDualError", "load_reirl_checkpoint", "check_resumed_settings", "ESS_WARN_FRACTION", "MODULE_RESIDUAL_TOL"]

ESS_WARN_FRACTION = 0.05
"""A fit whose effective sample size falls below this fraction of N is reported (warning + ``low_ess``)."""


MODULE_RESIDUAL_TOL = 10 * RESIDUAL_TOL
"""``REIRLModule``'s default ``residual_tol`` (1e-5): its theta is a float32 parameter, whose rounding alone
leaves a relative Eq. (7) residual of ~1e-6 when |theta| is ~50 (measured on the gridworld MLP recipe);
:func:`reirl_torch.fit.fit_reirl` works in float64 and uses 1e-6."""


class REIRLModule(ThetaSolve, L.LightningModule):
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
        hoeffding_range: which range enters that bound: ``"steps"`` (default; the paper's formula as written:
            the per-step feature range over the data times ``sum_t gamma^t``, a bound on every count's range)
            or ``"counts"`` (the range of the trajectory counts over the sampled trajectories themselves,
            ``sqrt(-ln(1 - delta) / (2 n)) * (max_j f_i^j - min_j f_i^j)``: the paper's row of the ball-in-a-cup
            reproduction, ``reirl_torch.reproduce.ball_in_cup.hoeffding_epsilon``; with 200-step trajectories the
            step bound is so loose that theta = 0 is optimal).
        optimizer: ``"lbfgs"`` (full batch; for a fixed feature map every epoch solves theta
            exactly, :func:`reirl_torch.fit.fit_reirl` in float64 in the counts' unit to ``residual_tol``,
            warm-started, so the fit ends converged whatever ``max_epochs``; under DDP every rank solves the
            same problem on the gathered counts; with learnable features one epoch = one torch L-BFGS step
            of ``lbfgs_max_iter`` iterations)
            or ``"adam"`` or ``"subgradient"`` (the paper's Eq. (8) ascent from theta = 0 with a fixed step
            size ``lr``, ``alpha_i = +1`` at ``theta_i = 0`` (:class:`reirl_torch.fit.Eq8Subgradient`);
            ``subgradient_steps`` steps per epoch, so ``max_epochs * subgradient_steps`` in all) or
            ``"proximal"`` (fixed feature maps: proximal gradient with exact soft thresholding of
            ``sum_i eps_i |theta_i|``, :class:`reirl_torch.fit.ProximalGradient`, ``lbfgs_max_iter``
            updates per epoch; use it when ``epsilon`` or ``hoeffding_delta`` is set: L-BFGS treats the
            kinks at theta_i = 0 as smooth, can stall, and then warns at the end of the fit; for a fixed
            feature map it is the exact solve as ``"lbfgs"``, whose solver handles the kinks).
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
        hoeffding_range: str = "steps",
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
        if regularization == "auto" and self._learnable_features():  # refused here, as the CLI does, not at fit start
            raise ValueError(
                f"REIRLModule(regularization='auto') needs a fixed feature map (it refits theta for every fold and "
                f"setting); these features have learnable weights ({type(self.feature_map).__name__}). Set l2 by hand "
                "(regularization=None).")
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
        """Input statistics of every (not yet fitted) MLPFeatures from the demos and the samples; the count scales
        of every (not yet fitted) StandardizedFeatures from the first round's samples (every rank's, under DDP)."""
        for m in [m for m in self.feature_map.modules() if isinstance(m, StandardizedFeatures) and not m.fitted]:
            with torch.no_grad():
                first = getattr(dm, "dual_view", lambda t: t)(dm.sampled[0])  # the trajectories the dual sees
                counts = m.base_counts(first.to(self.device), float(self.loss.gamma))
            counts, _ = self._all_sample_counts(counts, None)
            m.fit_counts(counts.cpu())
            self._counts_cache = None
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
        view = getattr(dm, "dual_view", lambda t: t)  # absorbing steps / segments, as the dual sees them
        if self.hparams.hoeffding_delta is not None and dm is not None and self.hparams.get("hoeffding_range", "steps") == "counts":
            with torch.no_grad():  # the range of every sampled trajectory's counts (every rank's, under DDP)
                counts, _ = self._all_sample_counts(self.loss.counts(view(Trajectories.cat(dm.sampled)).to(self.device)), None)
            eps = hoeffding_epsilon_of_counts(len(dm.expert), self.hparams.hoeffding_delta, counts)  # n: whole demonstrations (segments of one are not independent)
            self.loss.epsilon.copy_(eps.to(self.loss.epsilon.dtype))
        elif self.hparams.hoeffding_delta is not None and dm is not None:
            expert = view(dm.expert)
            with torch.no_grad():  # the ranges over valid steps only (padding is not a visited state)
                lo, hi = zip(*(t.to(self.device).feature_range(self.feature_map)
                               for t in (expert, view(Trajectories.cat(dm.sampled)))))
            fmin, fmax = torch.stack(lo).min(0).values, torch.stack(hi).max(0).values
            if self.loss.distributed:  # the feature ranges over every rank's samples
                torch.distributed.all_reduce(fmin, op=torch.distributed.ReduceOp.MIN)
                torch.distributed.all_reduce(fmax, op=torch.distributed.ReduceOp.MAX)
            eps = hoeffding_epsilon(len(dm.expert), self.hparams.hoeffding_delta, self.loss.gamma, expert.horizon, fmin, fmax)
            self.loss.epsilon.copy_(eps.to(self.loss.epsilon.dtype))
        if self.hparams.regularization == "auto" and dm is not None:
            if self.selection is None:
                self._select_regularization(dm)
            elif self.hparams.hoeffding_delta is not None:  # resumed: epsilon was just recomputed from delta
                self.loss.epsilon.mul_(float(self.selection["choice"]["epsilon_scale"]))

    def training_step(self, batch: TensorDict, batch_idx: int) -> torch.Tensor:
        # |theta| is checked after each optimizer step (on_train_epoch_end), not here: an L-BFGS line search
        # may try (and reject) far points
        self._last_batch = batch
        if self.hparams.optimizer == "bilevel":
            if self.loss.distributed:
                raise ValueError("REIRLModule(optimizer='bilevel') runs on one process; use optimizer='adam' under DDP.")
            self._solve_theta(batch)
        elif self._exact_theta_solve():  # convergence, not budgets: theta exactly optimal for these samples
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
        self.fit_diagnostics = self.current_diagnostics(gather=True)  # (DDP: every rank's samples, on every rank)
        if self.fit_diagnostics is not None and self.global_rank == 0:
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
        if (self._exact_theta_solve() and self.loss.distributed and getattr(self, "_inner_converged", False)
                and not self._rounds_pending(dm)):
            self.trainer.should_stop = True  # DDP: every rank solved the same gathered problem to the tolerance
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
        dm.adaptive_round(self)  # the data module's kind of round (exact-model or model-free)
        self._counts_cache = None

    def configure_optimizers(self):
        if self._exact_theta_solve():  # theta is set by fit_reirl in training_step: no torch optimizer step
            warnings.filterwarnings("ignore", message=r".*configure_optimizers.*returned.*None.*")
            return None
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
        where = "--ckpt_path checkpoint"
        # the same check of loaded state as load_reirl_checkpoint, here where every resume passes (also
        # --ckpt_path last / hpc, which Lightning resolves itself): finite, |theta| within the package's limit
        validation.check_loaded_state(checkpoint.get("state_dict"), where)
        check_resumed_settings(checkpoint.get("hyper_parameters"), dict(self.hparams), where)
        dm = getattr(getattr(self, "_trainer", None), "datamodule", None)
        if dm is not None and hasattr(dm, "hparams"):
            saved = checkpoint.get("datamodule_hyper_parameters") or {}
            check_resumed_settings({k: saved.get(k) for k in ("env", "env_kwargs") if k in saved},
                                    {k: dm.hparams.get(k) for k in ("env", "env_kwargs") if k in saved}, where)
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



def check_resumed_settings(saved: Any, given: dict[str, Any], where: str) -> None:
    """A resumed fit continues the fit the checkpoint holds: a setting given now that differs from the saved
    one (``--model.l2 5``, ``--model.features onehot``, another env) is refused, never silently replaced by
    the file's value."""
    import json

    if not isinstance(saved, dict):
        return
    plain = lambda v: json.loads(json.dumps(v, default=str))  # noqa: E731 - as a checkpoint stores it
    differ = [k for k in given if not str(k).startswith("_") and k != "trusted_modules" and k in saved
              and plain(saved[k]) != plain(given[k])]
    if differ:
        shown = "; ".join(f"{k}: {plain(saved[k])!r} in the checkpoint, {plain(given[k])!r} now" for k in differ[:3])
        raise validation.UserError(
            f"{where} was written with other settings ({shown}); a resumed fit continues that fit: drop the changed "
            "options to resume it, or start a new fit without --ckpt_path.")


def load_reirl_checkpoint(
    path: str | Path, map_location: Any = "cpu", trusted_modules: list[str] | None = None, **overrides: Any
) -> REIRLModule:
    """Load a ``REIRLModule`` checkpoint safely; nothing in it is executed or imported before it is checked
    (:func:`reirl_torch.lightning.loading.read_reirl_checkpoint`: local files only, CRC-checked,
    ``weights_only=True``, class paths against :func:`loader_trusted_modules`, never the file's own list).

    Raises:
        ValueError: naming the file and what is wrong with it (for an untrusted module: how to trust it).
    """
    return read_reirl_checkpoint(REIRLModule, path, map_location=map_location, trusted_modules=trusted_modules, **overrides)
