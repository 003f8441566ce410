"""A venv of its own for a reference library (imitation, Stable-Baselines3), never the project's.

Our exact torch goes in first, so that pip fetches no CUDA build; then a dry run with ``--report`` must neither
replace torch nor bring ``nvidia-*`` packages before the requirements are installed. Used by
``bench_imitation.py`` and ``bench_ppo_sb3.py`` (run as scripts from this folder).
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path


def build_side_venv(venv: Path, requirements: list[str], ready_check: str, report: Path) -> Path:
    """Build ``venv`` with ``requirements`` (unless ``ready_check``, Python code, already runs there); its python.

    Raises:
        RuntimeError: when pip would replace torch or install ``nvidia-*`` packages (nothing is installed then).
    """
    import torch

    py = venv / "bin" / "python"
    if py.exists() and subprocess.run([py, "-c", ready_check], capture_output=True).returncode == 0:
        print(f"[setup] {venv} is ready")
        return py
    subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True)
    pin = f"torch=={torch.__version__.split('+')[0]}"
    subprocess.run([py, "-m", "pip", "install", "-q", pin], check=True)
    report.parent.mkdir(parents=True, exist_ok=True)
    subprocess.run([py, "-m", "pip", "install", "--dry-run", "-q", "--report", str(report), *requirements, pin],
                   check=True)
    planned = [item["metadata"]["name"].lower() for item in json.loads(report.read_text())["install"]]
    bad = [n for n in planned if n == "torch" or n.startswith("nvidia")]
    if bad:
        raise RuntimeError(f"[setup] pip would install {bad} into {venv} (a CUDA torch); stopped. Planned: {planned}")
    subprocess.run([py, "-m", "pip", "install", "-q", *requirements, pin], check=True)
    print(f"[setup] {venv}: installed {len(planned)} packages ({', '.join(planned)})")
    return py
