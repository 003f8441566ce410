"""The locomotion harness's control rows (``ppo_alive``: a constant survival reward; ``ppo_true``: the true
reward), from the same BC warm start and budget as the RE-IRL and GAIL rows. Smoke scale: no performance claim."""

from __future__ import annotations

import math

import pytest
import torch
from tensordict import TensorDict

from reirl_torch.reproduce import locomotion


def test_survival_reward_is_one_per_step():
    td = TensorDict({"observation": torch.randn(4, 5, 11)}, batch_size=[4, 5])
    assert torch.equal(locomotion.SurvivalReward().reward(td), torch.ones(4, 5))


@pytest.mark.slow  # kept out of the default suite for its time; `pytest -m slow` runs it
def test_control_row_runs_from_the_bc_warm_start_within_the_budget():
    method = "ppo_alive"  # ppo_true is the same path with reward=None (train_ppo on the env's reward, tested in test_ppo*)
    rec = locomotion.run_one("hopper", method, 0, settings=locomotion.QUICK)
    assert rec["method"] == method and rec["warm_start"] == "bc"
    assert rec["curve"][0]["env_steps"] == 0  # the BC start is the curve's first point
    assert 0 < rec["env_steps"] <= rec["budget"] + 4096 and rec["env_steps"] == rec["curve"][-1]["env_steps"]
    assert all(torch.isfinite(torch.tensor(c["normalized"])) for c in rec["curve"])


def test_unknown_method_is_refused_before_any_work():
    with pytest.raises(ValueError, match="ppo_alive"):
        locomotion.run_one("hopper", "ppo_random", 0, settings=locomotion.QUICK)


def test_rows_without_the_warm_start_are_named_apart_and_bad_warm_starts_are_refused():
    assert locomotion.row_name("gail", None) == "gail_scratch" and locomotion.row_name("gail", "bc") == "gail"
    with pytest.raises(ValueError, match="warm_start"):
        locomotion.run_one("hopper", "gail", 0, settings={**locomotion.QUICK, "warm_start": "expert"})


def test_true_reward_through_the_learned_reward_transform_is_the_env_reward_rescaled():
    from reirl_torch import envs
    from reirl_torch.ppo import make_learned_reward_env
    from reirl_torch import keys

    env = make_learned_reward_env(envs.make("hopper", batch_size=[2], seed=0), locomotion.TrueReward())
    env.transform.set_standardization(0.0, 2.0)
    td = env.rollout(5)
    torch.testing.assert_close(td["next", keys.REWARD], td["next", keys.TRUE_REWARD] / 2.0)


def test_cli_from_scratch_passes_warm_start_none(monkeypatch, tmp_path):
    from reirl_torch.cli import main as cli_main

    seen = {}
    monkeypatch.setattr(locomotion, "reproduce_locomotion", lambda **kw: seen.update(kw))
    assert cli_main(["reproduce", "locomotion", "--from-scratch", "--methods", "reirl,ppo_true", "--seeds", "3",
                     "--out", str(tmp_path)]) == 0
    assert seen["settings"] == {"warm_start": None} and seen["methods"] == ("reirl", "ppo_true") and seen["seeds"] == 3
    assert cli_main(["reproduce", "locomotion", "--quick", "--out", str(tmp_path)]) == 0
    assert seen["settings"] == locomotion.QUICK  # the BC warm start stays the default


class _Stop(Exception):
    pass


def test_tuned_gail_row_hands_gail_its_declared_discriminator_settings(monkeypatch):
    """The settings reach reirl_torch.baselines.gail.gail (stopped there: the runs are the slow test below).

    What comes before the call (the expert's and the uniform policy's reference returns, BC, its evaluation) is
    stubbed: it takes ~9 s per row and decides nothing here."""
    from reirl_torch.baselines import gail as gail_module
    from reirl_torch.reproduce import control

    seen: list[dict] = []

    def spy(*args, **kw):
        seen.append({k: kw.get(k) for k in ("disc_steps", "grad_penalty")})
        raise _Stop

    monkeypatch.setattr(gail_module, "gail", spy)
    monkeypatch.setattr(control, "references", lambda task, seed, episodes=None: {"expert": 1.0, "random": 0.0})
    monkeypatch.setattr(control, "_eval_fn", lambda *a, **k: (lambda actor: {"normalized": 0.0, "return": 0.0}))
    monkeypatch.setattr(locomotion, "_bc_actor", lambda cfg, demos, seed: (None, [0.0]))
    for method in ("gail", "gail_tuned"):
        with pytest.raises(_Stop):
            locomotion.run_one("hopper", method, 0, settings=locomotion.QUICK)
    assert seen == [{"disc_steps": None, "grad_penalty": None}, locomotion.HOPPER["gail_tuned"]]


@pytest.mark.slow  # kept out of the default suite for its time; `pytest -m slow` runs it
def test_tuned_gail_row_passes_its_declared_discriminator_settings(monkeypatch):
    from reirl_torch.baselines import gail as gail_module

    seen: list[dict] = []
    real = gail_module.gail

    def spy(*args, **kw):
        seen.append({k: kw.get(k) for k in ("disc_steps", "grad_penalty")})
        return real(*args, **kw)

    monkeypatch.setattr(gail_module, "gail", spy)
    for method in ("gail", "gail_tuned"):
        rec = locomotion.run_one("hopper", method, 0, settings=locomotion.QUICK)
        assert rec["method"] == method and math.isfinite(rec["final"])
    assert seen == [{"disc_steps": None, "grad_penalty": None}, locomotion.HOPPER["gail_tuned"]]
