"""Reward feature maps: ``nn.Module``s from a step tensordict to ``[..., k]`` features.

The reward of RE-IRL is linear in the features, ``R(s, a) = sum_i theta_i f_i(s, a)`` (section 2);
a feature map may itself be learned (:class:`MLPFeatures`), in which case the dual is no longer concave.

Example:
    >>> import torch
    >>> from tensordict import TensorDict
    >>> from reirl_torch import keys
    >>> from reirl_torch.features import TabularFeatures, TimeGaussianFeatures, LinearReward
    >>> fmap = TabularFeatures(torch.eye(3), key=keys.STATE, names=["a", "b", "c"])
    >>> td = TensorDict({keys.STATE: torch.tensor([[0, 2]]), keys.STEP_COUNT: torch.tensor([[0, 1]])}, [1, 2])
    >>> fmap(td).shape
    torch.Size([1, 2, 3])
    >>> TimeGaussianFeatures(fmap, num_bases=4, horizon=2)(td).shape
    torch.Size([1, 2, 12])
    >>> LinearReward(fmap, torch.tensor([1.0, 2.0, 3.0]))(td)[keys.LEARNED_REWARD]
    tensor([[1., 3.]])
"""

from reirl_torch.features.absorbing import AbsorbingFeatures
from reirl_torch.features.base import FeatureMap
from reirl_torch.features.linear import LinearFeatures
from reirl_torch.features.mlp import MLPFeatures
from reirl_torch.features.polynomial import PolynomialFeatures
from reirl_torch.features.rbf import RBFFeatures
from reirl_torch.features.reward import LinearReward
from reirl_torch.features.standardized import StandardizedFeatures
from reirl_torch.features.tabular import TabularFeatures
from reirl_torch.features.time_gaussian import TimeGaussianFeatures

__all__ = [
    "FeatureMap",
    "AbsorbingFeatures",
    "LinearFeatures",
    "TabularFeatures",
    "TimeGaussianFeatures",
    "MLPFeatures",
    "PolynomialFeatures",
    "RBFFeatures",
    "StandardizedFeatures",
    "LinearReward",
]
