"""The tensordict fast path changes no result of from_any, is idempotent, and stays off unchecked versions."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule

from reirl_torch import tensordict_shim


@dataclasses.dataclass
class _Point:
    x: torch.Tensor


def _results() -> list:
    """What from_any and a TensorDictModule give for every kind of input the fast path could meet."""
    t = torch.arange(3.0)
    objs = [t, torch.nn.Parameter(torch.ones(2)), {"a": torch.zeros(2)}, (torch.zeros(1), torch.ones(1)),
            [1.0, 2.0], _Point(torch.zeros(2)), np.zeros(2), TensorDict({"a": torch.zeros(2)}, [2]), 3.0]
    out = [TensorDict.from_any(o) for o in objs]
    mod = TensorDictModule(torch.nn.Linear(2, 2), in_keys=["x"], out_keys=["y"])
    torch.manual_seed(0)
    mod.module.reset_parameters()
    td = mod(TensorDict({"x": torch.ones(4, 2)}, [4]))
    return [out[0] is t, *[type(o).__name__ for o in out], out[2]["a"].tolist(), td["y"].tolist()]


def test_results_are_identical_with_and_without_the_fast_path():
    tensordict_shim.remove()
    assert not tensordict_shim.is_applied()
    before = _results()
    assert tensordict_shim.apply(tensordict_shim.CHECKED_VERSIONS[0])
    after = _results()
    assert before == after and before[0] is True


def test_apply_is_idempotent_and_remove_restores_the_original():
    tensordict_shim.remove()
    original = TensorDict.from_any.__func__
    assert tensordict_shim.apply("0.14.3") and tensordict_shim.apply("0.14.3")
    wrapped = TensorDict.from_any.__func__
    assert wrapped is not original and wrapped.__wrapped__ is original  # one wrapper, not two
    tensordict_shim.remove()
    assert TensorDict.from_any.__func__ is original
    tensordict_shim.apply("0.14.3")


@pytest.mark.parametrize("version", ["0.14.2", "0.15.0", "1.0.0"])
def test_an_unchecked_version_is_left_alone(version):
    tensordict_shim.remove()
    try:
        assert tensordict_shim.apply(version) is False
        assert not tensordict_shim.is_applied()
    finally:
        tensordict_shim.apply("0.14.3")


def test_the_fast_path_skips_the_package_lookup(monkeypatch):
    import importlib.util

    calls = []
    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: calls.append(name) or real(name, *a))
    tensordict_shim.apply("0.14.3")
    TensorDict.from_any(torch.zeros(2))
    assert "pandas" not in calls
    tensordict_shim.remove()
    TensorDict.from_any(torch.zeros(2))
    assert "pandas" in calls  # the lookup the fast path saves
    tensordict_shim.apply("0.14.3")
