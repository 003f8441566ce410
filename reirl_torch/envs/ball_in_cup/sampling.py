"""The sampling policy pi of section 5.3 as a TorchRL policy: open-loop movements with parameters z ~ pi.

:class:`ParameterMixture` is the exploration distribution over the 42 movement-primitive parameters (an equal
mixture of isotropic Gaussians around the demonstrations at several scales; the same draws and densities as
``reirl_torch.reproduce.ball_in_cup.ExplorationMixture``). :class:`MovementPrimitivePolicy` draws one z per
episode at its first step (``step_count == 0``) and then plays the open-loop movement
``MovementPrimitive.accelerations(z)`` step by step, so a TorchRL collector on
:class:`~reirl_torch.envs.ball_in_cup.BallInCupBatchedEnv` records the same trajectories as
``BallInCupSimulator.rollout`` of the same z.

The recorded log-probabilities: the dynamics are deterministic given z (from the nominal start), so the
density of a trajectory is the density of its z, ``ln pi(tau) = ln pi(z)``; the policy writes it under
``keys.SAMPLING_LOG_PROB`` at the first step and 0 at every later step (the actions after the first are a
function of z), so the per-trajectory sum the importance weights use (``sum_t ln pi(a_t|s_t)``) is
``ln pi(z)``. With the baseline U = pi (``REIRLDataModule(baseline="sampling")``, the paper's "the baseline
policy is the user's exploration policy") every weight is exactly 1 and D(tau) cancels as in Eq. (8).

Example:
    >>> import torch
    >>> from tensordict import TensorDict
    >>> pi = MovementPrimitivePolicy(seed=0)
    >>> td = pi(TensorDict({"step_count": torch.zeros(2, dtype=torch.long)}, [2]))
    >>> td["action"].shape, bool((td["sampling_log_prob"] < 0).all())
    (torch.Size([2, 3]), True)
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase

from reirl_torch import keys
from reirl_torch.envs.ball_in_cup.primitives import MovementPrimitive
from reirl_torch.resources import resolve_path

__all__ = ["DEMOS_PATH", "SAMPLE_SCALES", "ACTION_LIMIT", "ParameterMixture", "MovementPrimitivePolicy"]

DEMOS_PATH = "package://reirl_torch/data/ball_in_cup_demos.pt"
"""The shipped movements (``recipes/ball_in_cup/make_demos.py``): their ``params[expert_index]`` are the centres."""

SAMPLE_SCALES: tuple[float, ...] = (0.5, 1.0, 2.0)
"""Default exploration scales: those of the reproduction (``reirl_torch.reproduce.ball_in_cup.SAMPLE_SCALES``)."""

ACTION_LIMIT = 40.0
"""|a| limit in m/s^2: the actuators' ctrlrange (``assets/ball_in_cup.xml``), which ``BallInCupSimulator.rollout``
also clamps to. The policy writes the clamped action (the one the env executes and the spec admits)."""

RECONSTRUCTION_TOL = 1e-4
"""m/s^2: a recorded action sequence is an open-loop movement of this primitive when the movement re-fitted to
it reproduces every action to this (float32 rounding of the actions is ~1e-6)."""


class ParameterMixture:
    """``pi(z) = 1/(M J) sum_m sum_j N(z; c_m, s_j^2 I)``: Gaussian exploration around M centres at J scales.

    Args:
        centres: ``[M, P]`` centres (the demonstrations' movement parameters).
        scales: per-parameter standard deviations ``s_j``.

    Example:
        >>> pi = ParameterMixture(torch.zeros(2, 3, dtype=torch.float64), (0.5, 2.0))
        >>> z = pi.sample(5, torch.Generator().manual_seed(0))
        >>> z.shape, pi.log_prob(z).shape
        (torch.Size([5, 3]), torch.Size([5]))
    """

    def __init__(self, centres: torch.Tensor, scales: Sequence[float]) -> None:
        if not isinstance(centres, torch.Tensor) or centres.ndim != 2 or centres.shape[0] == 0:
            raise ValueError(f"centres must be a non-empty [M, P] tensor, got {getattr(centres, 'shape', centres)!r}.")
        if not bool(torch.isfinite(centres).all()):
            raise ValueError("centres has NaN/inf entries; give finite movement parameters.")
        scales = tuple(float(s) for s in scales)
        if not scales or any(not (s > 0 and math.isfinite(s)) for s in scales):
            raise ValueError(f"scales must be positive finite numbers, got {scales!r}.")
        self.centres = centres.to(torch.float64)
        self.scales = scales

    def sample(self, n: int, generator: torch.Generator | None = None) -> torch.Tensor:
        """``[n, P]`` draws (component = uniform centre x uniform scale)."""
        M, P = self.centres.shape
        m = torch.randint(0, M, (n,), generator=generator)
        j = torch.randint(0, len(self.scales), (n,), generator=generator)
        s = torch.tensor(self.scales, dtype=torch.float64)[j]
        return self.centres[m] + s[:, None] * torch.randn(n, P, generator=generator, dtype=torch.float64)

    def log_prob(self, z: torch.Tensor) -> torch.Tensor:
        """Exact ``ln pi(z)``, ``[n]`` (logsumexp over the M J components)."""
        P = z.shape[1]
        d2 = torch.cdist(z.to(torch.float64), self.centres) ** 2  # [n, M]
        parts = [-0.5 * d2 / s**2 - P * math.log(s) - 0.5 * P * math.log(2 * math.pi) for s in self.scales]
        return torch.logsumexp(torch.cat(parts, 1), 1) - math.log(self.centres.shape[0] * len(self.scales))


def _load_centres(demos_path: str) -> tuple[torch.Tensor, int, float]:
    path = resolve_path(demos_path, "demos_path")
    try:
        demos = torch.load(path, weights_only=True)
    except FileNotFoundError:
        raise FileNotFoundError(f"MovementPrimitivePolicy: demos_path {demos_path!r} does not exist; give the movements "
                                "file written by recipes/ball_in_cup/make_demos.py (default: the shipped one).") from None
    except Exception as e:  # noqa: BLE001 - a pickle (refused by weights_only), a corrupt or foreign file
        raise ValueError(f"MovementPrimitivePolicy: demos_path {demos_path!r} is not a movements file of plain tensors "
                         f"({type(e).__name__}; a pickled object is never loaded); write it with "
                         "recipes/ball_in_cup/make_demos.py.") from None
    params, index = (demos.get("params"), demos.get("expert_index")) if isinstance(demos, dict) else (None, None)
    if not (isinstance(params, torch.Tensor) and params.ndim == 2 and params.is_floating_point()
            and isinstance(index, torch.Tensor) and not index.is_floating_point() and index.numel()):
        raise ValueError(f"MovementPrimitivePolicy: demos_path {demos_path!r} must hold a dict with 'params' [M, 42] "
                         "(float) and 'expert_index' (integers) (the file of recipes/ball_in_cup/make_demos.py).")
    if int(index.min()) < 0 or int(index.max()) >= params.shape[0]:
        raise ValueError(f"MovementPrimitivePolicy: demos_path {demos_path!r}: expert_index {index.tolist()} is outside "
                         f"the {params.shape[0]} movements of 'params'.")
    if not bool(torch.isfinite(params).all()):
        raise ValueError(f"MovementPrimitivePolicy: demos_path {demos_path!r}: 'params' has NaN/inf entries.")
    centres = params[index].to(torch.float64)
    num_bases = int(demos.get("num_bases", 15))
    duration = float(demos.get("duration", 1.5))
    return centres, num_bases, duration


class MovementPrimitivePolicy(TensorDictModuleBase):
    """Open-loop sampling policy: z ~ :class:`ParameterMixture` at each episode's first step, then its movement.

    Reads ``keys.STEP_COUNT`` (``[*B]``, 0 at an episode's first step); writes ``keys.ACTION`` ``[*B, 3]``
    (``MovementPrimitive.accelerations(z)[t]``, clamped to :data:`ACTION_LIMIT`, 0 after the primitive's
    horizon) and ``keys.SAMPLING_LOG_PROB`` ``[*B]`` (``ln pi(z)`` at step 0, else 0; see the module
    docstring). Each env of the batch keeps its own z until its next step 0.

    Args:
        demos_path: the movements file whose demonstrations (``params[expert_index]``) are the centres, and whose
            ``num_bases`` / ``duration`` set the primitive (default: the shipped file).
        scales: the exploration scales (default :data:`SAMPLE_SCALES`).
        seed: seed of the policy's own generator (a collector reseeds it: ``set_seed``); None: torch's RNG.

    Example:
        >>> pi = MovementPrimitivePolicy(scales=[1.0], seed=0)
        >>> pi.mixture.centres.shape, pi.mp.num_params
        (torch.Size([10, 42]), 42)
    """

    def __init__(self, demos_path: str = DEMOS_PATH, scales: Sequence[float] = SAMPLE_SCALES, seed: int | None = None) -> None:
        super().__init__()
        if isinstance(scales, (str, bytes)) or not isinstance(scales, Sequence):
            raise TypeError(f"MovementPrimitivePolicy: scales must be a list of numbers, e.g. [0.5, 1.0, 2.0], got {scales!r}.")
        centres, num_bases, duration = _load_centres(str(demos_path))
        self.demos_path = str(demos_path)
        self.mp = MovementPrimitive(num_bases=num_bases, duration=duration)
        if centres.shape[1] != self.mp.num_params:
            raise ValueError(f"MovementPrimitivePolicy: the centres of {demos_path!r} have {centres.shape[1]} parameters, the "
                             f"primitive ({num_bases} bases) has {self.mp.num_params}.")
        self.mixture = ParameterMixture(centres, scales)
        self.in_keys = [keys.STEP_COUNT]
        self.out_keys = [keys.ACTION, keys.SAMPLING_LOG_PROB]
        self.generator: torch.Generator | None = None
        self._actions: torch.Tensor | None = None  # [n, T, 3] float32, the current movement of each env
        self._log_pz: torch.Tensor | None = None  # [n] float64
        self._started: torch.Tensor | None = None  # [n] bool
        if seed is not None:
            self.set_seed(seed)

    def set_seed(self, seed: int) -> None:
        """(Re)seed the policy's own generator."""
        self.generator = torch.Generator().manual_seed(int(seed))

    def movements(self, z: torch.Tensor) -> torch.Tensor:
        """``[n, T, 3]`` float32 actions of the movements ``z`` ``[n, 42]`` (clamped, as executed)."""
        return self.mp.accelerations(z).to(torch.float32).clamp(-ACTION_LIMIT, ACTION_LIMIT)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        t = tensordict.get(keys.STEP_COUNT, None)
        if t is None:
            raise KeyError(f"MovementPrimitivePolicy reads {keys.STEP_COUNT!r} (0 at an episode's first step); the input "
                           f"has {sorted(map(str, tensordict.keys()))}. Use it on BallInCupBatchedEnv / BallInCupEnv.")
        batch = tensordict.batch_size
        t = t.reshape(-1).long() if t.numel() == batch.numel() else None
        if t is None:
            raise ValueError(f"MovementPrimitivePolicy: {keys.STEP_COUNT!r} must hold one step per env of the batch {tuple(batch)}.")
        n = t.numel()
        if self._actions is None or self._actions.shape[0] != n:
            if not bool((t == 0).all()):
                raise ValueError("MovementPrimitivePolicy: every env must start at step_count 0 (an episode's first "
                                 f"step) before the policy can play its movement; got step counts {t.tolist()[:8]}.")
            T = self.mp.horizon
            self._actions = torch.zeros(n, T, 3, dtype=torch.float32)
            self._log_pz = torch.zeros(n, dtype=torch.float64)
            self._started = torch.zeros(n, dtype=torch.bool)
        new = (t == 0).nonzero().squeeze(-1)
        if new.numel():
            z = self.mixture.sample(int(new.numel()), self.generator)
            self._actions[new] = self.movements(z)
            self._log_pz[new] = self.mixture.log_prob(z)
            self._started[new] = True
        T = self._actions.shape[1]
        inside = t < T
        rows = torch.arange(n)
        action = torch.where(inside[:, None], self._actions[rows, t.clamp(max=T - 1)], torch.zeros(n, 3))
        log_prob = torch.where(t == 0, self._log_pz, torch.zeros(n, dtype=torch.float64)).to(torch.float32)
        tensordict.set(keys.ACTION, action.reshape(*batch, 3))
        tensordict.set(keys.SAMPLING_LOG_PROB, log_prob.reshape(batch))
        return tensordict

    def movement_parameters(self, actions: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``(z [N, 42], ok [N])``: the movement parameters of recorded ``[N, T, 3]`` action sequences.

        z is the least-squares fit of the primitive to the actions; ``ok`` says whether that movement reproduces
        every recorded action to :data:`RECONSTRUCTION_TOL` (else the sequence is no open-loop movement of this
        primitive, and its density under pi is 0). The default exploration never reaches the actuators' limit
        (|a| <= 17.5 m/s^2 on 1000 draws).

        Raises:
            ValueError: for actions at the limit :data:`ACTION_LIMIT`, where z is not identifiable.
        """
        if actions.ndim != 3 or actions.shape[-1] != 3:
            raise ValueError(f"actions must be [N, T, 3], got shape {tuple(actions.shape)}.")
        N, T_rec, _ = actions.shape
        T = min(T_rec, self.mp.horizon)
        A = self.mp.basis[:T]  # [T, p]
        y = actions[:, :T].to(torch.float64)  # [N, T, 3]
        p = A.shape[1]
        sol = torch.linalg.lstsq(A, y.permute(1, 0, 2).reshape(T, N * 3)).solution  # [p, N * 3]
        z = sol.reshape(p, N, 3).permute(1, 2, 0).reshape(N, 3 * p)
        clamped = (y.abs() >= ACTION_LIMIT).any(-1).any(-1)
        if bool(clamped.any()):
            raise ValueError(
                f"MovementPrimitivePolicy: the actions of trajectories {clamped.nonzero().squeeze(-1).tolist()[:8]} reach the "
                f"actuators' limit +-{ACTION_LIMIT} m/s^2, where different movements z give the same clamped actions: z, "
                "and so ln pi(z), cannot be recovered from them. Keep the ln pi recorded when they were sampled "
                "(keys.SAMPLING_LOG_PROB), or sample with smaller exploration scales.")
        recon = self.movements(z)[:, :T]
        ok = (recon - actions[:, :T].to(torch.float32)).abs().amax((1, 2)) <= RECONSTRUCTION_TOL
        if T_rec > T:  # after the primitive's horizon the cup is at rest: the actions are 0
            ok = ok & (actions[:, T:].abs().amax((1, 2)) == 0)
        return z, ok

    def log_prob_td(self, td: TensorDictBase) -> torch.Tensor:
        """``[N, T]`` ln pi of recorded trajectories ``td`` ``[N, T]``: ``ln pi(z)`` of the movement their actions
        are (:meth:`movement_parameters`) at the first step, ``-inf`` there when they are no movement of this
        primitive, 0 at every later step (what the policy recorded when it sampled them)."""
        if td.batch_dims != 2:
            raise ValueError(f"MovementPrimitivePolicy.log_prob_td needs trajectories [N, T], got batch {tuple(td.batch_size)}.")
        z, ok = self.movement_parameters(td.get(keys.ACTION))
        lp = torch.where(ok, self.mixture.log_prob(z), torch.full_like(ok, -math.inf, dtype=torch.float64))
        out = torch.zeros(td.batch_size, dtype=torch.float64)
        out[:, 0] = lp
        return out.to(torch.float32)
