"""The README's Results table stays readable: at most 12 rows, no cell over 160 characters, the declared columns,
and each row's command is one the repository runs."""

from __future__ import annotations

from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
MAX_ROWS, MAX_CELL = 12, 160
COLUMNS = ["task", "RE-IRL", "best control or baseline", "verdict", "command"]


def results_table(readme: str) -> list[list[str]]:
    """The cells of the first markdown table under ``## Results`` (header first, the rule line left out)."""
    if "\n## Results\n" not in readme:
        raise AssertionError("the README has no '## Results' section")
    section = readme.split("\n## Results\n", 1)[1].split("\n## ", 1)[0]
    rows = [ln for ln in section.splitlines() if ln.startswith("|")]
    if len(rows) < 2:
        raise AssertionError("the README's Results section has no table")
    return [[c.strip() for c in ln.strip().strip("|").split("|")] for ln in rows if not set(ln) <= set("|-: ")]


def problems(readme: str) -> list[str]:
    """Every way the Results table breaks the limits, named (empty: it keeps them)."""
    header, *rows = results_table(readme)
    out = []
    if header != COLUMNS:
        out.append(f"columns {header}, want {COLUMNS}")
    if len(rows) > MAX_ROWS:
        out.append(f"{len(rows)} rows, at most {MAX_ROWS}")
    for row in rows:
        if len(row) != len(header):
            out.append(f"row {row[0]!r} has {len(row)} cells, the header {len(header)}")
        out += [f"row {row[0]!r}: a cell of {len(c)} characters (at most {MAX_CELL}): {c[:40]}..."
                for c in row if len(c) > MAX_CELL]
        if not row[-1].startswith("`") or not row[-1].endswith("`"):
            out.append(f"row {row[0]!r}: the command cell {row[-1]!r} is not one command in backticks")
    return out


def test_readme_results_keep_the_limits():
    assert problems((ROOT / "README.md").read_text()) == []


@pytest.mark.parametrize("table, match", [
    ("| task | RE-IRL | best control or baseline | verdict | command |\n|---|---|---|---|---|\n"
     + "".join(f"| t{i} | 1 | 2 | ok | `reirl fit` |\n" for i in range(13)), "13 rows"),
    ("| task | RE-IRL | best control or baseline | verdict | command |\n|---|---|---|---|---|\n"
     f"| t | {'x' * 161} | 2 | ok | `reirl fit` |\n", "161 characters"),
    ("| task | RE-IRL | verdict |\n|---|---|---|\n| t | 1 | ok |\n", "columns"),
    ("| task | RE-IRL | best control or baseline | verdict | command |\n|---|---|---|---|---|\n"
     "| t | 1 | 2 | ok | see the docs |\n", "not one command"),
])
def test_the_check_fails_on_a_table_over_the_limits(table, match):
    found = problems(f"# x\n\n## Results\n\n{table}\n## More\n")
    assert any(match in p for p in found), found


def test_every_results_command_parses():
    from test_readme import _check_command

    for row in results_table((ROOT / "README.md").read_text())[1:]:
        _check_command(row[-1].strip("`").split())
