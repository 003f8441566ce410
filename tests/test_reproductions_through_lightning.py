"""The reproductions call :func:`reirl_torch.fit.fit_reirl` on precomputed counts (hundreds of fits per figure);
users call ``REIRLDataModule`` / ``REIRLModule`` (Lightning). On a reproduction's own data, both give the same theta.

The project asks that the reproductions either run through the user-facing framework or say why they don't. They
don't (one Trainer per (method, N, seed) record would only add overhead to a fixed-counts convex fit); this
test is the evidence that the two paths are one estimator: Figure 2's RE-IRL record, fitted through the
Lightning path from the same demonstrations and samples (``demos_path`` / ``samples_path``), lands on the
record's theta to float32 precision.
"""

from __future__ import annotations

import lightning.pytorch as L
import pytest
import torch

from reirl_torch.lightning import REIRLDataModule, REIRLModule
from reirl_torch.protocol import expert_demonstrations, resolve_model, uniform_samples
from reirl_torch.reproduce import tabular


@pytest.mark.parametrize(("env", "num_samples", "run"), [("racetrack", 50, 1), ("gridworld", 20, 0)])
def test_figure2_reirl_record_is_the_lightning_fit(tmp_path, env, num_samples, run):
    model = resolve_model(env)
    seeds = tabular.run_seeds(0, run, num_samples)
    demos = expert_demonstrations(model, 10, seed=seeds["demos"])
    samples = uniform_samples(model, num_samples, seed=seeds["samples"])
    # the reproduction's record (reirl_torch.reproduce.tabular: FIGURE2_REIRL = L-BFGS, l2 = 1, float64)
    theta_record = tabular.fit_reirl_theta(tabular._counts(model, demos).mean(0), tabular._counts(model, samples))

    demos.save(tmp_path / "demos.pt")
    samples.save(tmp_path / "samples.pt")
    L.seed_everything(0)
    dm = REIRLDataModule(env=env, demos_path=str(tmp_path / "demos.pt"), samples_path=str(tmp_path / "samples.pt"),
                         num_demos=10, num_samples=num_samples)
    module = REIRLModule(env=env, features="model", optimizer="lbfgs", l2=tabular.FIGURE2_REIRL["l2"], lbfgs_max_iter=50)
    trainer = L.Trainer(max_epochs=3, logger=False, enable_checkpointing=False, enable_progress_bar=False,
                        enable_model_summary=False, default_root_dir=tmp_path)
    trainer.fit(module, datamodule=dm)

    assert theta_record.abs().max() > 0.1  # a non-trivial fit
    torch.testing.assert_close(module.theta.detach().double(), theta_record, rtol=1e-4, atol=1e-4)
