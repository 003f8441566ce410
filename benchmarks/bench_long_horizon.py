"""The long-horizon locomotion study's archived records, read through the package's locomotion protocol.

The study's experiments (estimator ablation, projection steps, online refits, probes, GAIL to 1M, ...) were modes of
this script; its records stay under ``benchmarks/records/long_horizon/`` and ``git log`` holds the code that made
them (``docs/long_horizon.md`` names each record's commit). What runs now is the package's
``reirl reproduce locomotion`` (:mod:`reirl_torch.reproduce.locomotion`); this script only reads the archive:

* ``--archive``: the archived runs that are protocol methods, as the protocol's table (IQM with 95 % intervals);
* ``--figure=PATH``: also their bars, by the protocol's figure code (``docs/long_horizon.png``).

Run: ``PYTHONPATH=. python benchmarks/bench_long_horizon.py --archive [--figure=docs/long_horizon.png]``
"""

from __future__ import annotations

import sys


def parse_args(argv: list[str]) -> tuple[bool, str | None]:
    """``(archive, figure)`` of a command line, every argument checked before any work (``SystemExit`` naming it).

    Example:
        >>> parse_args(["--archive", "--figure=out.png"])
        (True, 'out.png')
    """
    bad = [a for a in argv if a != "--archive" and not a.startswith("--figure=")]
    if bad or not argv:
        raise SystemExit(f"bench_long_horizon: give --archive [--figure=PATH]; got {argv}. The study's modes are gone: "
                         "`reirl reproduce locomotion` runs the protocol, and git log holds the old modes.")
    figure = next((a.split("=", 1)[1] for a in argv if a.startswith("--figure=")), None)
    return "--archive" in argv or figure is not None, figure


def main(argv: list[str]) -> int:
    from reirl_torch.reproduce.locomotion_archive import archive_summary

    _, figure = parse_args(argv)
    print(archive_summary(figure=figure))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
