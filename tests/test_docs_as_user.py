"""The docs' own flows, run as a stranger would: each in an empty folder, with the installed ``reirl`` console
script and ``python``, in a subprocess whose ``sys.path`` holds no repository folder (no ``PYTHONPATH``; the
working folder is the user's own). A file a page asks you to write is the page's block whose first line
names it; a command is the page's line, with only the progress bar turned off and, for ``recover``, a
smaller PPO budget."""

from __future__ import annotations

import os
import re
import shlex
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
DOCS = ROOT / "docs"
REIRL = shutil.which("reirl", path=str(Path(sys.executable).parent)) or shutil.which("reirl")
QUIET = ["--trainer.enable_progress_bar", "false", "--trainer.enable_model_summary", "false"]
VERDICT = re.compile(r"^fit: (ok|ok, low ESS) \(.*optimality_residual=\S+ <= \S+ \(converged\)", re.M)

pytestmark = pytest.mark.skipif(REIRL is None, reason="the reirl console script is not installed")


def _env() -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "REIRL_TRUSTED_MODULES")}
    return {**env, "OMP_NUM_THREADS": "1", "MPLBACKEND": "Agg"}


def run(args: list[str], cwd: Path, timeout: int = 600) -> subprocess.CompletedProcess:
    exe = REIRL if args[0] == "reirl" else sys.executable if args[0] == "python" else args[0]
    return subprocess.run([exe, *args[1:]], cwd=cwd, env=_env(), capture_output=True, text=True, timeout=timeout)


def blocks(page: str, lang: str) -> list[str]:
    text = (DOCS / page).read_text()
    return [m.group(2) for m in re.finditer(r"^```(\w*)\n(.*?)^```", text, re.S | re.M) if m.group(1) == lang]


def write_named(page: str, folder: Path) -> list[str]:
    """Write every block of ``page`` whose first line is ``# <file>...`` into ``folder``; their names."""
    names = []
    for lang in ("python", "yaml"):
        for code in blocks(page, lang):
            m = re.match(r"# ([\w.]+\.(py|yaml))", code)
            if m:
                (folder / m.group(1)).write_text(code)
                names.append(m.group(1))
    return names


def bash_lines(page: str) -> list[list[str]]:
    return [shlex.split(line, comments=True) for code in blocks(page, "bash") for line in code.splitlines()
            if line.strip() and not line.lstrip().startswith("#")]


def line_starting(page: str, *prefix: str) -> list[str]:
    for words in bash_lines(page):
        if words[: len(prefix)] == list(prefix):
            return words
    raise AssertionError(f"docs/{page} has no command starting with {' '.join(prefix)!r}")


def fit_ok(proc: subprocess.CompletedProcess) -> str:
    """The fit's verdict line: exit 0, a converged fit, one verdict, nothing warned from Lightning's frames."""
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert VERDICT.search(proc.stdout), proc.stdout[-2000:]
    assert proc.stdout.count("\nfit: ") + proc.stdout.startswith("fit: ") == 1
    assert "not a result" not in proc.stdout and "effective sample size" not in proc.stderr, proc.stderr[-2000:]
    return next(ln for ln in proc.stdout.splitlines() if ln.startswith("next: "))[len("next: "):]


def small_recover(words: list[str]) -> list[str]:
    """A ``reirl recover`` line with a PPO budget a test can afford (the page's own settings otherwise)."""
    out = list(words)
    if "--frames" in out:
        i = out.index("--frames")
        del out[i : i + 2]
    return [*out, "--frames", "1024", "--episodes", "2", "--quiet"]


def test_any_env_yaml_example_converges(tmp_path):
    (yaml_block,) = blocks("any_env.md", "yaml")
    (tmp_path / "any_env.yaml").write_text(yaml_block)
    fit_ok(run(["reirl", "fit", "--config", "any_env.yaml", *QUIET], tmp_path))


def _demos(folder: Path) -> None:
    assert {"make_demos.py", "mc_features.py", "mountaincar.yaml"} <= set(write_named("bring_your_own.md", folder))
    made = run(["python", "make_demos.py"], folder)
    assert made.returncode == 0 and "20 demonstrations" in made.stdout, made.stderr
    assert (folder / "runs/demos/mountaincar.npz").is_file()


def test_bring_your_own_npz_gym_env_local_features_and_normalized_score(tmp_path):
    _demos(tmp_path)
    # 2. the env has no recipe, the .npz holds the demonstrations: the page's line as it is
    nxt = fit_ok(run([*line_starting("bring_your_own.md", "reirl", "fit", "--name", "mountaincar"), *QUIET], tmp_path))
    assert nxt == "reirl recover --ckpt runs/fit/mountaincar/last.ckpt"
    # 3. a feature map in the working folder, trusted by name; the next: hint carries the trust
    nxt = fit_ok(run([*line_starting("bring_your_own.md", "reirl", "fit", "--name", "mc_height"), *QUIET], tmp_path))
    assert nxt == "reirl recover --ckpt runs/fit/mc_height/last.ckpt --trust mc_features"
    # 4. recover, normalized by the demonstrations' own mean return (they carry rews) ...
    first = line_starting("bring_your_own.md", "reirl", "recover", "--ckpt", "runs/fit/mountaincar/last.ckpt")
    by_demos = run(small_recover(first), tmp_path)
    assert by_demos.returncode == 0, by_demos.stderr[-3000:]
    assert re.search(r"expert: +-12\d\.\d+ .*mean return of the fit's demonstrations", by_demos.stdout), by_demos.stdout
    assert re.search(r"normalized: +-?\d+\.\d+ +\(0 = random, 1 = expert\)", by_demos.stdout), by_demos.stdout
    # ... or by --expert-return; this line is the fit's next: hint as printed, plus its options
    second = line_starting("bring_your_own.md", "reirl", "recover", "--ckpt", "runs/fit/mc_height/last.ckpt")
    assert second[: len(shlex.split(nxt))] == shlex.split(nxt)
    given = run(small_recover(second), tmp_path)
    assert given.returncode == 0, given.stderr[-3000:]
    assert re.search(r"expert: +-110\.000 .*--expert-return", given.stdout), given.stdout
    assert re.search(r"normalized: +-?\d+\.\d+", given.stdout)


@pytest.mark.slow
def test_bring_your_own_yaml_gives_the_same_fit(tmp_path):
    _demos(tmp_path)
    flags = run([*line_starting("bring_your_own.md", "reirl", "fit", "--name", "mountaincar"), *QUIET], tmp_path)
    fit_ok(flags)
    as_file = run(["reirl", "fit", "--config", "mountaincar.yaml", *QUIET], tmp_path)
    fit_ok(as_file)
    theta = [ln for p in (flags, as_file) for ln in p.stdout.splitlines() if ln.startswith("theta = ")]
    assert len(theta) == 2 and theta[0] == theta[1]


def test_mistakes_are_answered_before_any_framework_loads(tmp_path):
    """A misspelt option, a value of the wrong type, a missing or incomplete demonstration file and a missing
    checkpoint are one line each, and the process never imported torch or Lightning to say so."""
    import numpy as np

    np.savez(tmp_path / "incomplete.npz", observation=np.zeros((3, 2)), action=np.zeros(3))
    cases = [
        (["fit", "racetrack", "--trainer.max_epochz", "3"], 2, "did you mean --trainer.max_epochs?"),
        (["fit", "racetrack", "--trainer.max_epochs", "abc"], 1, "--trainer.max_epochs 'abc' is invalid"),
        (["fit", "racetrack", "--data.demos_path", "nothere.npz"], 1, "an .npz of transitions"),
        (["fit", "racetrack", "--data.demos_path", "incomplete.npz"], 1, "missing array(s) obs, acts, next_obs"),
        (["evaluate", "--ckpt", "runs/fit/none/last.ckpt"], 1, "does not exist"),
        (["recover", "--ckpt", "nothere.ckpt"], 1, "does not exist"),
    ]
    probe = ("import sys\nfrom reirl_torch.cli import main\ntry:\n    main(sys.argv[1:])\nexcept SystemExit as e:\n"
             "    print(e.code if isinstance(e.code, str) else '', file=sys.stderr)\n    code = e.code if isinstance(e.code, int) else 1\n"
             "else:\n    code = 0\nprint('loaded:', [m for m in ('torch', 'lightning', 'torchrl') if m in sys.modules])\n"
             "sys.exit(code)")
    for argv, status, words in cases:
        proc = run(["python", "-c", probe, *argv], tmp_path, timeout=120)
        err = [ln for ln in proc.stderr.splitlines() if ln.strip()]
        assert proc.returncode == status and len(err) == 1 and words in err[0], (argv, proc.stderr)
        assert "loaded: []" in proc.stdout, (argv, proc.stdout)
    assert not (tmp_path / "runs").exists()


def test_short_help_and_bare_reirl(tmp_path):
    helped = run(["reirl", "fit", "--help"], tmp_path, timeout=120)
    assert helped.returncode == 0 and len(helped.stdout.splitlines()) < 60
    for words in ("racetrack", "--name", "--trust", "--help-all", "--data.demos_path", "--trainer.max_epochs", "fit: ok"):
        assert words in helped.stdout, words
    bare = run(["reirl"], tmp_path, timeout=120)
    assert bare.returncode == 2 and bare.stderr.startswith("usage: reirl")


def test_loader_errors_list_the_accepted_formats(tmp_path, monkeypatch):
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "minari"))
    from reirl_torch.demo_files import DEMO_FORMATS, load_demonstrations_from
    from reirl_torch.errors import MissingFileError, UserError

    (tmp_path / "garbage.pt").write_bytes(b"not a torch file")
    for path, error in ((tmp_path / "garbage.pt", UserError), (tmp_path / "none.pt", MissingFileError),
                        ("minari:nobody/nothing-v0", MissingFileError)):
        with pytest.raises(error) as e:
            load_demonstrations_from(str(path))
        assert str(e.value).endswith(f"demos_path accepts {DEMO_FORMATS}.")
