"""How :class:`~reirl_torch.lightning.module.REIRLModule` solves theta and judges it on the current data:
the exact solve for the current features (:func:`reirl_torch.fit.fit_reirl` to the residual tolerance, or
the reward prior's whitened problem), every rank's sample counts gathered under DDP, the held-out rule of
``regularization="auto"``, the fit's trust diagnostics and the check that the dual is bounded.

:class:`ThetaSolve` is a mixin of ``REIRLModule`` (it reads the module's ``loss``, ``feature_map`` and
``hparams``); it holds no state of its own and adds no hyperparameter.

Example:
    >>> from reirl_torch.lightning import REIRLModule
    >>> issubclass(REIRLModule, ThetaSolve)
    True
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

import torch
from tensordict import TensorDict

from reirl_torch import keys
from reirl_torch.data import Trajectories
from reirl_torch.lightning.datamodule import _global_seed
from reirl_torch.objectives import optimality_residual
from reirl_torch.objectives.diagnostics import FitDiagnostics, fit_diagnostics
from reirl_torch.objectives.distributed import global_mean

if TYPE_CHECKING:
    from reirl_torch.lightning.datamodule import REIRLDataModule

__all__ = ["ThetaSolve", "UnboundedDualError"]

_UNBOUNDED_FIX = ("Change one of: add or raise l2 (model.l2, e.g. 1.0), sample more trajectories (data.num_samples), "
                  "sample closer to the expert (adaptive rounds: data.resample_every), use a baseline U / sampling "
                  "policy that covers the expert's behaviour, or use fewer / bounded features.")


class UnboundedDualError(ValueError):
    """The RE-IRL dual is unbounded on these samples: theta runs off to infinity (-g(theta) -> -inf)."""



class ThetaSolve:
    """The exact theta solve, the held-out rule and the trust diagnostics of ``REIRLModule`` (a mixin)."""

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
        # with segments, a fold holds out whole demonstrations and whole sampled episodes
        demo_groups = dm.dual_view(dm.expert, return_source=True)[1]
        sample_groups = dm.dual_view(Trajectories.cat(dm.sampled), return_source=True)[1]
        table = select_regularization(demos, counts, lw, self.loss.epsilon.detach(), seed=_global_seed(dm.seed),
                                      demo_groups=demo_groups, sample_groups=sample_groups)
        self.selection = table
        self.loss.l2 = float(table["choice"]["l2"])
        self.loss.epsilon.mul_(float(table["choice"]["epsilon_scale"]))

    def current_diagnostics(self, hull_test: bool = True, gather: bool = False) -> FitDiagnostics | None:
        """:func:`~reirl_torch.objectives.diagnostics.fit_diagnostics` of theta on the current data (None before any
        batch); ``hull_test=False`` skips the LP where ``l2 > 0`` makes it informational only (checkpoints written
        during the fit).

        Under DDP each rank holds a shard of the samples: with ``gather`` every rank's sample counts are gathered
        in the one-process order (:meth:`_all_sample_counts`, a collective: every rank must call it, as
        ``on_fit_end`` does), so the diagnostics are the one-process fit's; without it the answer is None.
        """
        cache = self._counts_cache
        if self.loss.distributed:
            return self._gathered_diagnostics(hull_test) if gather else None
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

    def _gathered_diagnostics(self, hull_test: bool) -> FitDiagnostics | None:
        """Under DDP: the diagnostics on the expert counts averaged over ranks and every rank's samples."""
        cache = self._counts_cache
        if cache is not None:  # (the cached expert counts are already the mean over every rank's demonstrations)
            inputs = cache[1]
            fe, fs, lw = inputs[keys.EXPERT_COUNTS], inputs[keys.SAMPLE_COUNTS], inputs.get(keys.LOG_WEIGHTS, None)
        else:
            batch = getattr(self, "_last_batch", None)
            if batch is None:
                return None
            with torch.no_grad():
                fe = global_mean(self.loss.counts(batch[keys.EXPERT]))
            fs, lw = self._batch_counts(batch)[1:]
        fs, lw = self._all_sample_counts(fs.detach(), None if lw is None else lw.detach())
        return fit_diagnostics(self.theta.detach(), fe.detach(), fs, lw, self.loss.epsilon.detach(), l2=float(self.loss.l2),
                               tolerance=self.hparams.residual_tol, hull_test=hull_test)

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
                "of the sampled counts, so -g(theta) -> -inf as theta grows. " + _UNBOUNDED_FIX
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
        """theta*(phi) for the current feature weights (bilevel inner problem; for fixed features the whole
        fit), exactly: :func:`reirl_torch.fit.fit_reirl` to ``residual_tol``, warm-started from theta."""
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
        fs, lw = self._all_sample_counts(fs, lw)
        res = fit_reirl(fe, fs, lw, self.loss.epsilon.detach(), l2=float(self.loss.l2), tol=self.hparams.residual_tol,
                        theta_init=theta0 if bool(torch.isfinite(theta0).all()) else None, warn=False,
                        optimizer="proximal" if bool((self.loss.epsilon > 0).any()) else "lbfgs", hull_test=False)
        if res.status == "unbounded":  # the exact LP test (fit_reirl), before any step: not a result
            raise UnboundedDualError(
                f"the RE-IRL dual is unbounded on these samples (epoch {self.current_epoch}, l2 = {float(self.loss.l2):g}): "
                f"the expert's feature counts (within the epsilon box) lie outside the convex hull of the "
                f"{fs.shape[0]} sampled counts (exact LP test), so -g(theta) -> -inf as theta grows. " + _UNBOUNDED_FIX)
        with torch.no_grad():
            self.loss.theta.copy_(res.theta.to(self.loss.theta.dtype))
        self._inner_status = res.status
        self._inner_converged = res.diagnostics is not None and bool(res.diagnostics.converged)

    def _exact_theta_solve(self) -> bool:
        """Whether every epoch solves theta exactly (``lbfgs`` / ``proximal`` on a fixed feature map)."""
        return self.hparams.optimizer in ("lbfgs", "proximal") and not self._learnable_features()

    def _all_sample_counts(self, fs: torch.Tensor, lw: torch.Tensor | None) -> tuple[torch.Tensor, torch.Tensor | None]:
        """Under DDP: every rank's sample counts and ln U/pi, concatenated in rank order, which is the one-process
        order (rank r holds the consecutive chunks r takes), so every rank solves the same problem as one process."""
        if not self.loss.distributed:
            return fs, lw
        import torch.distributed as dist

        parts: list[Any] = [None] * dist.get_world_size()
        dist.all_gather_object(parts, (fs.cpu(), None if lw is None else lw.cpu()))
        fs = torch.cat([q[0] for q in parts]).to(fs.device)
        lw = None if parts[0][1] is None else torch.cat([q[1] for q in parts]).to(fs.device)
        return fs, lw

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
