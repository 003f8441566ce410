"""Baselines of section 5: model-based MaxEnt IRL, naive model-free MMP, k-NN classification.

* :class:`MaxEntIRL` (+ :func:`learn_model`): Ziebart et al. 2008 on a transition model learned from
  the uniformly sampled trajectories RE-IRL gets.
* :class:`MMP`: Maximum Margin Planning (Ratliff et al. 2006) with SARSA as the inner planner.
* :class:`KNNPolicy`: majority vote over the nearest demonstrated states (shortest-path distance).

Example:
    >>> from reirl_torch.baselines import MaxEntIRL, MMP, KNNPolicy
"""

from reirl_torch.baselines.knn import KNNPolicy
from reirl_torch.baselines.maxent import MaxEntIRL, learn_model
from reirl_torch.baselines.mmp import MMP

__all__ = ["MaxEntIRL", "MMP", "KNNPolicy", "learn_model"]
