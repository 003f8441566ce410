"""Hardening, data: the ``Trajectories`` constructor under garbage, log-probabilities, atomic save."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict

from reirl_torch import keys
from reirl_torch.data import Trajectories


def _td(N=4, T=5, **extra):
    d = {keys.ACTION: torch.zeros(N, T, dtype=torch.long), keys.STATE: torch.zeros(N, T, dtype=torch.long)}
    d.update(extra)
    return TensorDict(d, [N, T])


def test_positive_sampling_log_probs_of_discrete_actions_are_refused():
    with pytest.raises(ValueError, match="positive entries"):
        Trajectories(_td(**{keys.SAMPLING_LOG_PROB: torch.full((4, 5), 0.3)}))


def test_continuous_actions_may_have_positive_log_densities():
    td = TensorDict(
        {
            keys.ACTION: torch.zeros(4, 5, 2),
            keys.SAMPLING_LOG_PROB: torch.full((4, 5), 1.2),
            keys.BASELINE_LOG_PROB: torch.full((4, 5), 0.2),
        },
        [4, 5],
    )
    lw = Trajectories(td).log_importance_weights()
    torch.testing.assert_close(lw, torch.full((4,), -5.0))


def test_empty_batches_name_the_problem():
    with pytest.raises(ValueError, match="no trajectories"):
        Trajectories(_td(N=0))
    with pytest.raises(ValueError, match="T = 0"):
        Trajectories(_td(T=0))


def test_save_is_atomic_and_leaves_no_temp_files(tmp_path, monkeypatch):
    p = tmp_path / "demos.pt"
    Trajectories(_td()).save(p)
    before = p.read_bytes()

    def boom(obj, f, *a, **k):
        f.write(b"partial")
        raise KeyboardInterrupt  # interrupted mid-write

    monkeypatch.setattr(torch, "save", boom)
    with pytest.raises(KeyboardInterrupt):
        Trajectories(_td(N=7)).save(p)
    monkeypatch.undo()
    assert p.read_bytes() == before
    assert sorted(x.name for x in tmp_path.iterdir()) == ["demos.pt"]
    assert len(Trajectories.load(p)) == 4


_DTYPES = [torch.float32, torch.float64, torch.float16, torch.int64, torch.int32, torch.bool, torch.uint8]


def _random_value(g: torch.Generator, N: int, T: int):
    r = torch.randint(0, 10, (1,), generator=g).item()
    shape = [N, T] + ([] if r < 5 else [torch.randint(0, 3, (1,), generator=g).item()])
    dtype = _DTYPES[torch.randint(0, len(_DTYPES), (1,), generator=g).item()]
    v = torch.randn(shape, generator=g) * 10.0 ** torch.randint(-3, 39, (1,), generator=g).item()
    if r in (1, 6) and v.numel():
        v.view(-1)[torch.randint(0, v.numel(), (1,), generator=g).item()] = float("nan")
    if r in (2, 7) and v.numel():
        v.view(-1)[0] = float("-inf")
    if dtype == torch.bool:
        return v > 0
    if not dtype.is_floating_point:
        return v.clamp(-100, 100).to(dtype)
    return v.to(dtype)


@pytest.mark.parametrize("seed", range(5))
def test_fuzz_trajectories_constructor(seed):
    """Random keys/shapes/dtypes/NaN/huge values: a clear ValueError/TypeError, or a batch whose
    importance weights and counts are finite (or -inf weights = probability 0 under U)."""
    from reirl_torch.features import TabularFeatures

    g = torch.Generator().manual_seed(seed)
    names = [keys.ACTION, keys.STATE, keys.MASK, keys.STEP_COUNT, keys.SAMPLING_LOG_PROB, keys.BASELINE_LOG_PROB, keys.OBSERVATION]
    accepted = 0
    for _ in range(80):
        N, T = torch.randint(0, 5, (2,), generator=g).tolist()
        clean = torch.rand(1, generator=g).item() < 0.5
        content = dict(_td(N, T).items()) if clean else {}
        for name in names:
            if torch.rand(1, generator=g).item() < (0.15 if clean else 0.6):
                content[name] = _random_value(g, N, T)
        if torch.rand(1, generator=g).item() < 0.3:
            content[keys.MASK] = torch.rand(N, T, generator=g) < 0.7
        try:
            td = TensorDict(content, [N, T])
        except Exception:  # noqa: BLE001 - building the TensorDict itself is not under test
            continue
        if torch.rand(1, generator=g).item() < 0.1:
            td = [td]  # not a TensorDict at all
        try:
            traj = Trajectories(td)
        except (ValueError, TypeError) as e:
            assert str(e)
            continue
        accepted += 1
        lw = traj.log_importance_weights()
        if lw is not None:
            assert not torch.isnan(lw).any() and not (lw == float("inf")).any()
        st = traj.td.get(keys.STATE, None)
        if st is not None and st.shape == (N, T) and not st.is_floating_point():
            s = traj.td[keys.STATE].long().clamp(0, 2)
            traj.td.set(keys.STATE, s)
            counts = traj.feature_counts(TabularFeatures(torch.eye(3), key=keys.STATE), 0.9)
            assert torch.isfinite(counts).all()
    assert accepted > 0  # the generator also produces valid batches, which must pass
