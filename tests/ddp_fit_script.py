"""Fits run by ``tests/test_distributed.py``: ``python tests/ddp_fit_script.py OUT DEVICES``.

With DEVICES > 1 the fits run under ``Trainer(strategy="ddp", accelerator="cpu", devices=DEVICES)`` (gloo;
Lightning re-launches this script for the other ranks); each rank writes ``OUT/rank<r>.json`` with its
fitted theta, the loss of every training step (every L-BFGS closure evaluation) and the fit's ``fit: ...``
trust line. After the fits, the ranks also check the plain-torch ``sharded_negative_dual`` against
``negative_dual`` on the full data.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import torch

from reirl_torch.cli.fit_cli import verdict_line
from reirl_torch.lightning import REIRLDataModule, REIRLModule, fit_reward

ENV_KWARGS = {"size": 5}
MLP = {"class_path": "reirl_torch.features.MLPFeatures",
       "init_args": {"in_keys": [["next", "observation"]], "in_dims": [2], "num_features": 4, "hidden": [16]}}


class RecordingModule(REIRLModule):
    """REIRLModule that records the loss of every training step (every closure call of L-BFGS)."""

    def training_step(self, batch, batch_idx):
        loss = super().training_step(batch, batch_idx)
        self.step_losses.append(float(loss.detach()))
        return loss

    def on_fit_start(self) -> None:
        self.step_losses: list[float] = []
        super().on_fit_start()


def fits(devices: int) -> dict:
    """Small gridworld fits (L-BFGS / Eq. (8) subgradient with a Hoeffding epsilon; Adam; Adam + MLP features)."""
    trainer_kwargs = {"strategy": "ddp", "devices": devices} if devices > 1 else {}
    out = {}
    for name, hp, epochs in (
        ("lbfgs", dict(optimizer="lbfgs", l2=1.0, lbfgs_max_iter=10, hoeffding_delta=0.1), 3),
        ("adam", dict(optimizer="adam", lr=0.05, l2=1.0), 8),
        ("subgradient", dict(optimizer="subgradient", lr=0.05, subgradient_steps=5, hoeffding_delta=0.1), 2),
        ("mlp", dict(optimizer="adam", lr=0.01, l2=1.0, features=MLP), 4),  # gradients reach the feature map
    ):
        dm = REIRLDataModule(env="gridworld", env_kwargs=ENV_KWARGS, num_demos=4, num_samples=50,
                             demo_horizon=10, num_envs=25)  # no num_shards: the default chunks
        torch.manual_seed(0)  # the MLP's initial weights
        module = RecordingModule(env="gridworld", env_kwargs=ENV_KWARGS, **hp)
        fit_reward(module, dm, max_epochs=epochs, seed=3, **trainer_kwargs)
        out[name] = {
            "theta": module.theta.detach().tolist(),
            "feature_params": [float(p.detach().abs().sum()) for p in module.feature_map.parameters()],
            "losses": module.step_losses,
            "epsilon": module.loss.epsilon.tolist(),
            "local_samples": sum(len(t) for t in dm.sampled),
            # the `fit: ...` line `reirl fit` prints (on rank 0 only) from every rank's samples
            "trust_line": None if module.fit_diagnostics is None else verdict_line(
                module.fit_diagnostics, module.hparams.get("ess_warn_fraction")),
        }
    return out


def functional_check() -> dict:
    """Plain torch: the sharded dual and its averaged gradient against the 1-process ones on all the data."""
    import torch.distributed as dist

    from reirl_torch.objectives import average_gradients, negative_dual, sharded_negative_dual
    from reirl_torch.objectives.distributed import shard_bounds

    rank, size = dist.get_rank(), dist.get_world_size()
    g = torch.Generator().manual_seed(0)
    counts = torch.randn(101, 4, generator=g, dtype=torch.float64)
    log_w = torch.randn(101, generator=g, dtype=torch.float64)
    expert = counts[:7].mean(0) + 0.1
    theta0 = torch.tensor([0.3, -0.2, 0.1, 0.5], dtype=torch.float64)
    full = theta0.clone().requires_grad_(True)
    ref = negative_dual(full, expert, counts, log_w, 0.05)
    ref.backward()
    a, b = shard_bounds(101, rank, size)
    theta = theta0.clone().requires_grad_(True)
    loss = sharded_negative_dual(theta, expert, counts[a:b], log_w[a:b], 0.05)
    loss.backward()
    average_gradients([theta])
    from reirl_torch.fit import fit_reirl

    one = fit_reirl(expert, counts, log_w, 0.05, l2=0.5)
    sharded = fit_reirl(expert, counts[a:b], log_w[a:b], 0.05, l2=0.5, distributed=True)
    sub_one = fit_reirl(expert, counts, log_w, 0.05, optimizer="subgradient", steps=20, step_size=0.1)
    sub = fit_reirl(expert, counts[a:b], log_w[a:b], 0.05, optimizer="subgradient", steps=20, step_size=0.1, distributed=True)
    return {
        "value_error": abs(float(loss.detach()) - float(ref.detach())),
        "grad_error": float((theta.grad - full.grad).abs().max()),
        "fit_reirl_theta_error": float((sharded.theta - one.theta).abs().max()),
        "subgradient_theta_error": float((sub.theta - sub_one.theta).abs().max()),
        "fit_reirl_theta": sharded.theta.tolist(),
        "fit_reirl_iterations": [one.iterations, sharded.iterations],
    }


if __name__ == "__main__":
    out_dir, devices = Path(sys.argv[1]), int(sys.argv[2])
    if len(sys.argv) > 3:
        torch.set_default_dtype(getattr(torch, sys.argv[3]))
    result = fits(devices)
    import torch.distributed as dist

    rank = dist.get_rank() if dist.is_initialized() else 0
    if devices > 1:
        if not dist.is_initialized():
            raise SystemExit("expected an initialized process group after the DDP fits")
        result["functional"] = functional_check()
        result["world_size"] = dist.get_world_size()
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / f"rank{rank}.json").write_text(json.dumps(result))
