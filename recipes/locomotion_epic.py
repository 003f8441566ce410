"""Locomotion's rewards judged apart from RL: the EPIC distance of every RE-IRL variant and no-fit control to the true reward.

Runs :func:`reirl_torch.reproduce.locomotion_epic.seed_epic` per (env, seed): the data, fits and controls of
``reirl reproduce locomotion`` for that seed, no PPO, and the EPIC distance over the coverage declared in
:data:`~reirl_torch.reproduce.locomotion_epic.EPIC_COVERAGE`. Writes ``OUT/results.json`` (after every seed; a rerun
with the same settings skips the seeds already there) and ``OUT/table.md`` (mean EPIC with a 95 % percentile
bootstrap interval over seeds).

Run: ``OMP_NUM_THREADS=1 python recipes/locomotion_epic.py --env hopper --seeds 0,1,2 --out runs/locomotion_epic``
(``--env hopper,halfcheetah`` for both; ``--quick`` for a smoke run of seconds).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from reirl_torch.reproduce import harness
from reirl_torch.reproduce import locomotion as loco
from reirl_torch.reproduce import locomotion_epic as le


def main(argv: list[str] | None = None) -> list[dict]:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--env", default="hopper", help="comma-separated envs of the protocol (hopper, halfcheetah)")
    p.add_argument("--seeds", default="0,1,2", help="comma-separated run seeds of the protocol")
    p.add_argument("--out", default="runs/locomotion_epic")
    p.add_argument("--quick", action="store_true", help="the protocol's --quick data and EPIC_QUICK's coverage")
    a = p.parse_args(argv)
    env_names = [e for e in a.env.split(",") if e]
    bad = [e for e in env_names if e not in loco.PROTOCOL["envs"]]
    if bad or not env_names:
        raise SystemExit(f"--env {a.env}: the protocol's envs are {loco.PROTOCOL['envs']}.")
    try:
        seeds = [int(s) for s in a.seeds.split(",") if s != ""]
    except ValueError:
        raise SystemExit(f"--seeds {a.seeds!r}: give comma-separated integers, e.g. 0,1,2.") from None
    if not seeds:
        raise SystemExit("--seeds: give at least one seed, e.g. 0,1,2.")
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    settings = {**le.EPIC_COVERAGE, **(le.EPIC_QUICK if a.quick else {})}
    header = {"epic_coverage": settings, "true_reward": le.TRUE_REWARD, "protocol": loco.protocol_settings(a.quick), "quick": a.quick}
    path = out / "results.json"
    records = harness.finished_records(path, **header) if harness.claim_out(out, header, file="results.json") else []
    done = {(r["env"], r["seed"]) for r in records}
    for env in env_names:
        for seed in seeds:
            if (env, seed) in done:
                continue
            recs = le.seed_epic(env, seed, quick=a.quick, settings=settings)
            records.extend(recs)
            harness.write_records(path, records, None, **header)
            print(f"[locomotion_epic] {env} seed {seed} ({recs[0]['wall_time_s']} s): "
                  + ", ".join(f"{r['method']} {r['epic']}" for r in recs), flush=True)
    rows = le.summarize(records)
    harness.write_records(path, records, rows, **header)
    harness.write_table(out / "table.md", le.format_table(rows), echo=True)
    return records


if __name__ == "__main__":
    main()
