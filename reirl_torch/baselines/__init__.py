"""Baselines of section 5: model-based MaxEnt IRL, naive model-free MMP, k-NN classification.

Example:
    >>> from reirl_torch.baselines import MaxEntIRL, MMP, KNNPolicy
"""

from reirl_torch.baselines.maxent import MaxEntIRL, learn_model

__all__ = ["MaxEntIRL", "learn_model"]
