"""RBFFeatures: bounded radial bases whose learned reward does not grow off the data."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict

from reirl_torch import keys
from reirl_torch.features import AbsorbingFeatures, LinearReward, RBFFeatures
from reirl_torch.features.factory import build_feature_map
from reirl_torch.features.rbf import kmeans_centers


def _td(x: torch.Tensor) -> TensorDict:
    return TensorDict({keys.NEXT: TensorDict({keys.OBSERVATION: x}, x.shape[:-1])}, x.shape[:-1])


def test_values_match_the_formula_on_scaled_inputs():
    c = torch.tensor([[0.0, 1.0], [2.0, -1.0], [0.5, 0.5]])
    fm = RBFFeatures([(keys.NEXT, keys.OBSERVATION)], [2], centers=c, bandwidth=0.7, scale=[2.0, 0.5])
    x = torch.randn(3, 4, 2, generator=torch.Generator().manual_seed(0))
    out = fm(_td(x))
    assert out.shape == (3, 4, 4) and fm.feature_names == ["1", "rbf0", "rbf1", "rbf2"]
    z = x / torch.tensor([2.0, 0.5])
    expected = torch.exp(-((z.unsqueeze(-2) - c) ** 2).sum(-1) / (2 * 0.7**2))
    torch.testing.assert_close(out[..., 1:], expected)
    assert (out[..., 0] == 1).all()


def test_reward_is_bounded_and_tends_to_the_bias_off_the_data():
    """A linear reward grows without bound along theta; the RBF reward goes to theta_bias far from every center."""
    fm = RBFFeatures.from_states([(keys.NEXT, keys.OBSERVATION)], [3], torch.randn(400, 3), 10, seed=1)
    theta = torch.randn(fm.num_features, generator=torch.Generator().manual_seed(2))
    reward = LinearReward(fm, theta)
    far = _td(torch.tensor([[1e3, -1e3, 1e3], [50.0, 0.0, 0.0]]))
    r_far = reward(far)[keys.LEARNED_REWARD]
    torch.testing.assert_close(r_far, theta[0].expand(2))
    near = fm(_td(torch.randn(1000, 3)))
    assert ((near >= 0) & (near <= 1)).all()


def test_no_bias_and_absorbing_wrapper():
    fm = RBFFeatures([(keys.NEXT, keys.OBSERVATION)], [1], centers=[[0.0]], bandwidth=1.0, bias=False)
    assert fm.num_features == 1 and fm.feature_names == ["rbf0"]
    wrapped = AbsorbingFeatures(RBFFeatures([(keys.NEXT, keys.OBSERVATION)], [1], centers=[[0.0]], bandwidth=1.0))
    assert wrapped.num_features == 3


def test_kmeans_is_deterministic_and_finds_separated_clusters():
    g = torch.Generator().manual_seed(0)
    blobs = torch.cat([torch.randn(200, 2, generator=g) * 0.05 + torch.tensor(m) for m in ([0.0, 0.0], [5.0, 5.0], [-5.0, 5.0])])
    a, b = kmeans_centers(blobs, 3, seed=3), kmeans_centers(blobs, 3, seed=3)
    torch.testing.assert_close(a, b)
    found = sorted(tuple(round(v) for v in row) for row in a.tolist())
    assert found == [(-5, 5), (0, 0), (5, 5)]
    state = torch.get_rng_state()
    kmeans_centers(blobs, 3, seed=4)
    assert torch.equal(state, torch.get_rng_state()), "kmeans_centers must not touch the global RNG"


def test_median_heuristic_bandwidth():
    fm = RBFFeatures.from_states(["observation"], [1], torch.tensor([[0.0], [1.0], [3.0]]), 3, seed=0)
    # the centers are the three points; their distances 1, 2, 3 have median 2
    assert fm.bandwidth == pytest.approx(2.0)
    assert sorted(fm.centers.flatten().tolist()) == [0.0, 1.0, 3.0]


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"centers": [[0.0, 1.0]], "bandwidth": 1.0}, r"sum\(in_dims\) = 1"),
        ({"centers": [], "bandwidth": 1.0}, "K >= 1"),
        ({"centers": [[float("nan")]], "bandwidth": 1.0}, "finite"),
        ({"centers": [[0.0]], "bandwidth": 0.0}, "bandwidth must be"),
        ({"centers": [[0.0]], "bandwidth": float("inf")}, "bandwidth must be"),
        ({"centers": [[0.0]], "bandwidth": 1.0, "scale": [-1.0]}, "scale must have"),
    ],
)
def test_bad_arguments_name_the_value(kwargs, match):
    with pytest.raises(ValueError, match=match):
        RBFFeatures(["observation"], [1], **kwargs)


def test_bad_states_and_center_counts():
    with pytest.raises(ValueError, match=r"states must be \[n, sum\(in_dims\) = 2\]"):
        RBFFeatures.from_states(["observation"], [2], torch.zeros(5, 3), 2)
    with pytest.raises(ValueError, match=r"num_centers must be in \[1, n = 5\]"):
        kmeans_centers(torch.zeros(5, 2), 6)


def test_wrong_input_shape_is_named():
    fm = RBFFeatures([(keys.NEXT, keys.OBSERVATION)], [2], centers=[[0.0, 0.0]], bandwidth=1.0)
    with pytest.raises(ValueError, match="has shape"):
        fm(_td(torch.zeros(4, 3)))


def test_builds_from_a_plain_spec_and_round_trips_its_state():
    src = RBFFeatures.from_states([["next", "observation"]], [2], torch.randn(100, 2), 4, seed=0, scale=[1.0, 2.0])
    spec = {"class_path": "reirl_torch.features.RBFFeatures",
            "init_args": {"in_keys": [["next", "observation"]], "in_dims": [2], "centers": src.centers.tolist(),
                          "bandwidth": src.bandwidth, "scale": src.scale.tolist()}}
    fm = build_feature_map(spec)
    fm.load_state_dict(src.state_dict())
    x = torch.randn(7, 2)
    torch.testing.assert_close(fm(_td(x)), src(_td(x)))


def test_missing_key_names_the_map_and_the_key():
    fm = RBFFeatures([(keys.NEXT, keys.OBSERVATION)], [2], centers=[[0.0, 0.0]], bandwidth=1.0)
    with pytest.raises(KeyError, match=r"RBFFeatures reads key \('next', 'observation'\)"):
        fm(TensorDict({keys.OBSERVATION: torch.zeros(3, 2)}, [3]))
