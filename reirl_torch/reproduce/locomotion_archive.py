"""The archived locomotion records read as the protocol's records: the numbers behind ``docs/long_horizon.md``.

The long-horizon study ran before :mod:`reirl_torch.reproduce.locomotion` declared one protocol; its records stay as
data under ``benchmarks/records/long_horizon/`` (true-reward PPO: ``benchmarks/ppo_mujoco/``). The runs that match a
protocol method (a fresh PPO from scratch on a frozen reward, GAIL, BC, the true reward, 10 fit demonstrations,
3 seeds, the same evaluation episodes and references) are mapped here onto the protocol's record format, so that
the protocol's own table and figure code (:func:`~reirl_torch.reproduce.locomotion.summarize`,
:func:`~reirl_torch.reproduce.locomotion.format_table`, :func:`~reirl_torch.reproduce.locomotion.plot`) draw them.

Two differences from the protocol remain and are named in every table: their budget (500k or 1M env steps, the
samplers' ~77k-175k steps not counted) and their samplers (the shipped BC actor, cloned from all 20 demonstrations).

Example:
    >>> [m for m, *_ in ARCHIVED][:3]
    ['reirl_linear', 'reirl_linear', 'reirl_rbf']
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

__all__ = ["ARCHIVED", "archived_records", "archive_summary"]

ARCHIVED: list[tuple[str, str, int, str]] = [
    # (protocol method, record file, budget, how its records map)
    ("reirl_linear", "records/long_horizon/recover_{env}_l2_1_1m.json", 1_000_000, "final_normalized"),
    ("reirl_linear", "records/long_horizon/recover_{env}_l2_1.json", 500_000, "final_normalized"),
    ("reirl_rbf", "records/long_horizon/rbf_steps_{env}.json", 500_000, "step_1"),
    ("true", "ppo_mujoco/1m_{env}/results.json", 1_000_000, "true_return"),
    ("gail", "records/long_horizon/gail_{env}_1m.json", 1_000_000, "final_normalized"),
    ("gail", "records/long_horizon/gail_{env}.json", 500_000, "final_normalized"),
    ("bc", "records/long_horizon/demo_sweep_{env}.json", 0, "bc_10_demos"),
]
"""The archived runs that are protocol methods. ``true``: the normalized variant of ``bench_ppo_mujoco.py`` on the
true reward, normalized by the references its seed shares with the frozen-reward runs; ``bc``: the demonstration
sweep's BC on 10 demonstrations, every step."""


def _benchmarks() -> Path:
    return Path(__file__).resolve().parents[2] / "benchmarks"


def _records(path: Path) -> list[dict]:
    return json.loads(path.read_text()).get("records", []) if path.is_file() else []


def archived_records(env: str, root: str | Path | None = None) -> list[dict[str, Any]]:
    """The archived runs of ``env`` as protocol records (``env``, ``method``, ``kind``, ``seed``, ``budget``,
    ``final_normalized``, ``status``, ``source``), in :data:`ARCHIVED` order."""
    from reirl_torch.reproduce.locomotion import kind_of

    root = Path(root) if root is not None else _benchmarks()
    refs = {r["seed"]: r["reference"] for r in _records(root / ARCHIVED[0][1].format(env=env)) if "reference" in r}
    out = []
    for method, pattern, budget, how in ARCHIVED:
        path = root / pattern.format(env=env)
        for r in _records(path):
            if how == "step_1" and r.get("step") != 1:
                continue
            if how == "bc_10_demos":
                if r.get("num_demos") != 10 or r.get("subsample") != 1:
                    continue
                value = r["bc_normalized"]
            elif how == "true_return":
                if r.get("variant") != "normalized" or r["seed"] not in refs:
                    continue
                ref = refs[r["seed"]]
                value = (r["final"] - ref["random"]) / (ref["expert"] - ref["random"])
            else:
                value = r.get("final_normalized")
            status = r.get("status", "ok") if value is not None else r.get("status", "no result")
            out.append({"env": env, "method": method, "kind": kind_of(method), "seed": r["seed"], "budget": budget,
                        "final_normalized": value, "status": status, "source": path.relative_to(root).as_posix()})
    return out


def archive_summary(envs: tuple[str, ...] = ("hopper", "halfcheetah"), root: str | Path | None = None,
                    figure: str | Path | None = None) -> str:
    """The archived records' table (IQM with 95 % intervals per env, method and budget), and with ``figure`` their
    bars (the 1M-step runs, BC beside them) drawn by the protocol's figure code."""
    from reirl_torch.reproduce.locomotion import format_table, plot, summarize

    records = [r for env in envs for r in archived_records(env, root)]
    by_budget: dict[tuple, list[dict]] = {}
    for r in records:
        by_budget.setdefault((r["source"],), []).append(r)
    summary = [row for group in by_budget.values() for row in summarize(group)]
    if figure is not None:
        plot([row for row in summary if row["budget"] in (0, 1_000_000)], figure)
    return format_table(summary)
