"""Every env refuses an invalid action before it steps: an invariant over EVERY registered env (and
gymnasium-backed ones), a new env is covered by being registered. Under ``python -O`` too (no asserts)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from torchrl.data import Bounded, Categorical

from reirl_torch import keys
from reirl_torch.envs import make, register, registered, test_kwargs

ROOT = Path(__file__).resolve().parent.parent
GYM = ["gym:CartPole-v1", "gym:Pendulum-v1", "gym:MountainCarContinuous-v0"]
NAMES = [*registered(), *GYM]


def _kwargs(name: str) -> dict:
    return {} if name.startswith("gym:") else test_kwargs(name)


def hostile_actions(spec) -> list[tuple[str, torch.Tensor | None]]:
    """Invalid actions for a batched leaf action spec."""
    shape = tuple(spec.shape)
    cases: list[tuple[str, torch.Tensor | None]] = [("missing", None)]
    if isinstance(spec, Categorical):
        n = int(spec.space.n)
        cases += [("float", torch.full(shape, 0.7)), ("float-integral", torch.zeros(shape)),
                  ("too-large", torch.full(shape, n, dtype=torch.long)), ("negative", torch.full(shape, -1, dtype=torch.long)),
                  ("extra-dim", torch.zeros(*shape, 2, dtype=torch.long)), ("bool", torch.zeros(shape, dtype=torch.bool))]
    else:
        low, high = spec.space.low, spec.space.high
        cases += [("nan", torch.full(shape, float("nan"))), ("inf", torch.full(shape, float("inf"))),
                  ("far-above", (high + 100 * (high - low).abs() + 1).to(spec.dtype)),
                  ("just-below", (low - 0.01 * (high - low).abs() - 0.01).to(spec.dtype)),
                  ("missing-dim", torch.zeros(shape[:-1], dtype=spec.dtype)),
                  ("extra-dim", torch.zeros(*shape, 2, dtype=spec.dtype)),
                  ("wrong-width", torch.zeros(*shape[:-1], shape[-1] + 1, dtype=spec.dtype))]
    return cases


def refuses_every_hostile_action(name: str) -> list[str]:
    """The failures (empty when every hostile action is refused with a ValueError/TypeError naming the
    action); written with explicit checks so that it means the same under ``python -O``."""
    env = make(name, **_kwargs(name))
    env.set_seed(0)
    failures = []
    for key, spec in env.full_action_spec.items(True, True):
        for case, action in hostile_actions(spec):
            td = env.reset()
            if action is None:
                td = td.exclude(key)
            else:
                td.set(key, action)
            try:
                env.step(td)
            except (ValueError, TypeError) as e:
                msg = str(e)
                if "action" not in msg:
                    failures.append(f"{name} {case}: message does not name the action: {msg}")
                if case in ("extra-dim", "missing-dim", "wrong-width", "wrong-batch") and str(tuple(spec.shape)) not in msg:
                    failures.append(f"{name} {case}: message does not name the expected shape {tuple(spec.shape)}: {msg}")
            except Exception as e:  # noqa: BLE001 - a raw broadcast/reshape error is a failure of the check
                failures.append(f"{name} {case}: {type(e).__name__}: {str(e)[:200]}")
            else:
                failures.append(f"{name} {case}: stepped")
        # a valid action still steps
        env.step(env.reset().set(key, spec.rand()))
    env.close()
    return failures


@pytest.mark.parametrize("name", NAMES)
def test_every_env_refuses_invalid_actions(name):
    failures = refuses_every_hostile_action(name)
    assert not failures, "\n".join(failures)


def test_a_newly_registered_env_is_checked_too():
    """An env of your own that checks nothing itself is covered by being built through make()."""
    from tensordict import TensorDict
    from torchrl.data import Composite, Unbounded
    from torchrl.envs import EnvBase

    class Careless(EnvBase):
        def __init__(self, batch_size=(3,)):
            super().__init__(batch_size=torch.Size(batch_size))
            self.observation_spec = Composite(observation=Unbounded(shape=(*batch_size, 1)), shape=batch_size)
            self.action_spec = Bounded(-1.0, 1.0, shape=(*batch_size, 2))
            self.reward_spec = Unbounded(shape=(*batch_size, 1))

        def _reset(self, td=None, **kw):
            return TensorDict({"observation": torch.zeros(*self.batch_size, 1)}, self.batch_size)

        def _step(self, td):
            a = td.get("action")
            return TensorDict({"observation": a.sum(-1, keepdim=True), "reward": a.sum(-1, keepdim=True),
                               "done": torch.zeros(*self.batch_size, 1, dtype=torch.bool),
                               "terminated": torch.zeros(*self.batch_size, 1, dtype=torch.bool)}, self.batch_size)

        def _set_seed(self, seed):
            return seed

    register("_careless_r2", Careless, test_kwargs={"batch_size": [3]})
    try:
        assert not refuses_every_hostile_action("_careless_r2")
    finally:
        from reirl_torch.envs import _REGISTRY

        _REGISTRY.pop("_careless_r2")


def test_the_package_has_no_assert_statement():
    """``python -O`` strips ``assert`` and ``if __debug__:`` blocks; with neither in the package, every check of
    reirl_torch means the same under -O (the subprocess test below runs one env of each kind end to end)."""
    import ast

    found = []
    for path in sorted((ROOT / "reirl_torch").rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Assert) or (isinstance(node, ast.Name) and node.id == "__debug__"):
                found.append(f"{path.relative_to(ROOT)}:{node.lineno}")
    assert not found, f"assert / __debug__ in the package (stripped by python -O; raise an error instead): {found}"


UNDER_O = ["gridworld", "cartpole", "hopper", "ball_in_cup", "gym:Pendulum-v1"]
"""One env of each kind for the -O run: tabular discrete, batched discrete, MuJoCo continuous (gymnasium-backed and
our own), a gymnasium env by name. Every registered env runs the same checks in-process above."""


def test_under_python_O():
    assert set(UNDER_O) <= set(NAMES), f"UNDER_O names an env that is not registered: {set(UNDER_O) - set(NAMES)}"
    code = ("import sys; sys.path.insert(0, 'tests'); import test_hardening_round2_actions as t\n"
            f"bad = [f for n in {UNDER_O!r} for f in t.refuses_every_hostile_action(n)]\n"
            "print('\\n'.join(bad) or 'ALL REFUSED')\n")
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    r = subprocess.run([sys.executable, "-O", "-c", code], cwd=ROOT, env=env, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0 and r.stdout.strip().endswith("ALL REFUSED"), (r.stdout[-3000:], r.stderr[-3000:])


def test_collected_data_is_the_executed_action():
    """A policy that writes a torque outside Pendulum's box is an error, never clipped into the data."""
    from tensordict.nn import TensorDictModule

    from reirl_torch.collection import collect_episodes

    class Strong(torch.nn.Module):
        def forward(self, obs):
            return torch.full((*obs.shape[:-1], 1), 5.0), torch.zeros(obs.shape[:-1])

    policy = TensorDictModule(Strong(), in_keys=[keys.OBSERVATION], out_keys=[keys.ACTION, keys.SAMPLING_LOG_PROB])
    with pytest.raises((ValueError, TypeError), match="action"):
        collect_episodes(lambda: make("gym:Pendulum-v1", batch_size=[2]), policy, 2, 5, baseline=None, seed=0)
