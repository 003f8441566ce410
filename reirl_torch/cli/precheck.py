"""``reirl fit``'s checks before any framework is imported, and its short ``--help``.

LightningCLI builds its parser from the signatures of ``REIRLModule.__init__``, ``REIRLDataModule.__init__``
and Lightning's ``Trainer.__init__``, which costs importing Lightning (seconds). The same signatures are read
here from the source files with :mod:`ast` (nothing is imported), so that a misspelt option, a value of
the wrong type, an unknown key in a recipe and a missing file are answered at once, before any framework
banner. LightningCLI still parses everything afterwards: these checks only refuse what it would refuse
later (an annotation they cannot read is left to it).

Example:
    >>> precheck_fit_argv(["--trainer.max_epochs", "5", "--model.l2", "0.5"])
    >>> suggest("max_epochz", ["max_epochs", "min_epochs"])
    'max_epochs'
"""

from __future__ import annotations

import ast
import difflib
import importlib.util
import sys
from functools import lru_cache
from pathlib import Path
from typing import Any

from reirl_torch.demo_files import DEMO_FORMATS, is_npz_file, npz_key_problem
from reirl_torch.errors import MissingFileError, UserError

__all__ = ["precheck_fit_argv", "fit_help", "suggest", "signature_of"]

_TOP_LEVEL = ("config", "ckpt_path", "seed_everything", "print_config", "weights_only", "optimizer", "lr_scheduler")
_SECTIONS = {"model": ("REIRLModule", "lightning"), "data": ("REIRLDataModule", "lightning"), "trainer": ("Trainer", None)}
_NOT_FILES = ("package://", "minari:")


def _source_files(owner: str | None) -> list[Path]:
    if owner is None:  # Lightning's Trainer: found without importing lightning (a top-level spec imports nothing)
        spec = importlib.util.find_spec("lightning")
        if spec is None or spec.origin is None:
            return []
        return [Path(spec.origin).parent / "pytorch" / "trainer" / "trainer.py"]
    return sorted((Path(__file__).resolve().parent.parent / owner).glob("*.py"))


@lru_cache(maxsize=None)
def signature_of(section: str) -> dict[str, tuple[str | None, Any]]:
    """``{parameter: (annotation source or None, default source or None)}`` of the ``__init__`` behind
    ``--<section>.*``."""
    cls_name, owner = _SECTIONS[section]
    for path in _source_files(owner):
        if not path.is_file():
            continue
        tree = ast.parse(path.read_text())
        for node in ast.walk(tree):
            if isinstance(node, ast.ClassDef) and node.name == cls_name:
                for item in node.body:
                    if isinstance(item, ast.FunctionDef) and item.name == "__init__":
                        return _params(item.args)
    return {}


def _params(args: ast.arguments) -> dict[str, tuple[str | None, Any]]:
    out: dict[str, tuple[str | None, Any]] = {}
    positional = [*args.posonlyargs, *args.args]
    defaults = [None] * (len(positional) - len(args.defaults)) + list(args.defaults)
    pairs = [*zip(positional, defaults), *zip(args.kwonlyargs, args.kw_defaults)]
    for arg, default in pairs:
        if arg.arg == "self":
            continue
        out[arg.arg] = (ast.unparse(arg.annotation) if arg.annotation is not None else None,
                        None if default is None else ast.unparse(default))
    return out


def suggest(name: str, names: list[str]) -> str | None:
    """The closest known name to a misspelt one (None when nothing is close)."""
    close = difflib.get_close_matches(name, names, n=1, cutoff=0.6)
    return close[0] if close else None


# ------------------------------------------------------------------ value types from annotations
def _alternatives(annotation: str) -> list[str] | None:
    """The ``|`` / ``Union`` / ``Optional`` alternatives of an annotation, or None when it is not one of those."""
    try:
        node = ast.parse(annotation, mode="eval").body
    except SyntaxError:
        return None

    def walk(n: ast.AST) -> list[str]:
        if isinstance(n, ast.BinOp) and isinstance(n.op, ast.BitOr):
            return walk(n.left) + walk(n.right)
        if isinstance(n, ast.Subscript) and isinstance(n.value, ast.Name) and n.value.id in ("Optional", "Union"):
            inner = n.slice.elts if isinstance(n.slice, ast.Tuple) else [n.slice]
            return [*[a for e in inner for a in walk(e)], *(["None"] if n.value.id == "Optional" else [])]
        return [ast.unparse(n)]

    return walk(node)


def _matches(value: Any, kind: str) -> bool | None:
    """Whether ``value`` (read as YAML) is of the simple type ``kind``; None when ``kind`` is not a simple type."""
    if kind == "None":
        return value is None
    if kind == "bool":
        return isinstance(value, bool)
    if kind in ("int", "float") and isinstance(value, str):  # "1e-3": YAML reads a string, jsonargparse a number
        try:
            value = int(value) if kind == "int" else float(value)
        except ValueError:
            return False
    if kind == "int":
        return isinstance(value, int) and not isinstance(value, bool)
    if kind == "float":
        return isinstance(value, (int, float)) and not isinstance(value, bool)
    if kind == "str":
        return not isinstance(value, (dict, list)) and value is not None
    return None


def check_value(flag: str, value: Any, annotation: str | None) -> None:
    """Refuse ``value`` when every alternative of ``annotation`` is a simple type and none matches.

    Raises:
        UserError: naming the option, the value and the type it must have.
    """
    kinds = _alternatives(annotation) if annotation else None
    if not kinds:
        return
    verdicts = [_matches(value, k) for k in kinds]
    if any(v is None or v for v in verdicts):
        return
    want = " or ".join("null" if k == "None" else ("true/false" if k == "bool" else k) for k in kinds)
    raise UserError(f"{flag} {value!r} is invalid: it must be {want} ({annotation}); e.g. "
                    f"{flag} {_example(kinds)} (`reirl fit --help-all` lists every option with its type).")


def _example(kinds: list[str]) -> str:
    return {"int": "10", "float": "0.5", "bool": "true", "str": "NAME"}.get(next((k for k in kinds if k != "None"), ""), "null")


# ------------------------------------------------------------------ the command line and the recipe
def _read_yaml(text: str) -> Any:
    import yaml

    try:
        return yaml.safe_load(text)
    except yaml.YAMLError:
        return text  # LightningCLI reads it as a string then
    except RecursionError:  # the same one-line refusal as the trust scan's (reirl_torch.trust.check_fit_class_paths)
        raise UserError("a config or command-line value is nested too deeply to check (hundreds of levels); "
                        "write it flat.") from None


def _unrecognized(flag: str, near: str | None) -> SystemExit:
    """An unknown option: one line on stderr (with the closest known one) and argparse's exit status 2."""
    hint = f" (did you mean {near}?)" if near else ""
    print(f"reirl fit: unrecognized arguments: {flag}. Check the spelling{hint}; `reirl fit --help` lists the common "
          "options, `reirl fit --help-all` every one.", file=sys.stderr)
    return SystemExit(2)


def _unknown(flag: str, section: str, name: str) -> SystemExit:
    near = suggest(name, list(signature_of(section)))
    return _unrecognized(flag, f"--{section}.{near}" if near else None)


def _check_entry(flag: str, section: str, path: list[str], value: Any, given: bool) -> None:
    params = signature_of(section)
    if not params:  # the source was not found (an unusual install): LightningCLI decides
        return
    name = path[0].removesuffix("+")
    if name not in params:
        raise _unknown(flag, section, name)
    if len(path) == 1 and given:
        check_value(flag, value, params[name][0])


def _check_config_file(path: Path) -> dict:
    """The recipe's own sections and keys, checked like the command line's; returns its entries."""
    data = _read_yaml(path.read_text()) if path.is_file() else None
    if not isinstance(data, dict):
        raise UserError(f"--config {path}: a recipe must be a YAML mapping of sections (model:, data:, trainer:), "
                        f"got {type(data).__name__}.")
    if "fit" in data and isinstance(data["fit"], dict):
        data = data["fit"]
    for key, value in data.items():
        if key in _SECTIONS:
            if value is None:
                continue
            if not isinstance(value, dict):
                raise UserError(f"--config {path}: section {key!r} must be a mapping of options, got {value!r}.")
            for name, v in value.items():
                _check_entry(f"{key}.{name} (in {path})", key, [str(name)], v, True)
        elif key not in _TOP_LEVEL:
            near = suggest(str(key), [*_SECTIONS, *_TOP_LEVEL])
            raise UserError(f"--config {path}: unknown top-level key {key!r}" + (f"; did you mean {near!r}?" if near else "")
                            + f" A recipe has {', '.join(_SECTIONS)} and {', '.join(_TOP_LEVEL[1:3])}.")
    return data


def _pairs(argv: list[str]) -> list[tuple[str, str | None]]:
    """``(--flag, value)`` of each option; a value-less flag (or one followed by another flag) gets None."""
    out, i = [], 0
    while i < len(argv):
        a = argv[i]
        if not a.startswith("--"):
            out.append(("", a))  # a stray positional: LightningCLI answers it
            i += 1
            continue
        if "=" in a:
            flag, value = a.split("=", 1)
            out.append((flag, value))
            i += 1
        elif i + 1 < len(argv) and not argv[i + 1].startswith("--"):
            out.append((a, argv[i + 1]))
            i += 2
        else:
            out.append((a, None))
            i += 1
    return out


def precheck_fit_argv(argv: list[str], check_files: bool = True) -> None:
    """Check ``reirl fit``'s LightningCLI arguments (recipe already resolved to ``--config FILE``) without
    importing any framework: option names, simple value types, the recipe's keys, and the local files named
    by ``--config``, ``--ckpt_path`` and ``data.demos_path`` / ``data.samples_path`` (``check_files=False``:
    all but the last, for a command line checked before its files are made).

    Raises:
        SystemExit: exit status 2 for an unknown option (one line on stderr, with the closest name).
        UserError: a value of the wrong type, an unknown recipe key, a missing file.
    """
    files: dict[str, Any] = {}
    for flag, value in _pairs(argv):
        if not flag:
            continue
        key = flag[2:]
        head, _, rest = key.partition(".")
        if head in _SECTIONS and rest:
            parsed = _read_yaml(value) if value is not None else None
            _check_entry(flag, head, rest.split("."), parsed, value is not None)
            if head == "data" and rest in ("demos_path", "samples_path"):
                files[rest] = parsed
        elif head in ("optimizer", "lr_scheduler") or key in _TOP_LEVEL:
            if key == "config" and value is not None:
                config = _check_config_file(Path(value))
                for name in ("demos_path", "samples_path"):
                    if isinstance(config.get("data"), dict) and name in config["data"]:
                        files[name] = config["data"][name]
                if config.get("ckpt_path") is not None:
                    files["ckpt_path"] = config["ckpt_path"]
            elif key == "ckpt_path" and value is not None:
                files["ckpt_path"] = value
        elif head in _SECTIONS:
            continue  # `--model '{...}'`: a whole section, LightningCLI's to read
        else:
            near = suggest(head, [*_TOP_LEVEL, *_SECTIONS])
            raise _unrecognized(flag, f"--{near}{'.' + rest if rest and near in _SECTIONS else ''}" if near else None)
    if check_files:
        _check_files(files)


def _check_files(files: dict[str, Any]) -> None:
    for name, value in files.items():
        if not isinstance(value, str) or not value or value.startswith(_NOT_FILES) or "://" in value:
            continue
        if name == "ckpt_path" and "/" not in value and not value.endswith(".ckpt"):
            continue  # last / best / hpc: names Lightning resolves itself
        if name == "demos_path" and Path(value).is_file() and is_npz_file(value):
            problem = npz_key_problem(value)
            if problem:
                raise UserError(f"{problem}. demos_path accepts {DEMO_FORMATS}.")
        if not Path(value).expanduser().exists():
            what = {"demos_path": f"demonstration file {value} does not exist; give one of: {DEMO_FORMATS}",
                    "samples_path": f"sample file {value} does not exist; give a Trajectories.save file or memmap folder",
                    "ckpt_path": f"--ckpt_path {value} does not exist; give a checkpoint written by `reirl fit` "
                                 "(e.g. runs/fit/<name>/last.ckpt)"}[name]
            raise MissingFileError(what + ".")


# ------------------------------------------------------------------ the short help
_COMMON = (
    ("--model.features SPEC", "the feature map, {class_path: ..., init_args: {...}} (nested: --model.features.init_args.X V)"),
    ("--model.optimizer NAME", "lbfgs (fixed features) | bilevel (learnable features) | adam | subgradient | proximal"),
    ("--model.l2 L", "the Gaussian prior on theta (default 1); --model.epsilon E: constraint (3)'s thresholds"),
    ("--data.env NAME", "a registered env (racetrack, cartpole, ...) or any gymnasium id as gym:<id>"),
    ("--data.demos_path PATH", "your demonstrations: .pt (Trajectories.save), memmap folder, .npz, minari:<id>"),
    ("--data.num_demos N", "draw N of the file's demonstrations (by the data seed)"),
    ("--data.num_samples N", "trajectories sampled under pi (default uniform); --data.sample_horizon T"),
    ("--data.resample_every K", "adaptive rounds: PPO on the current reward every K epochs"),
    ("--trainer.max_epochs E", "epochs (lbfgs stops as soon as theta is optimal)"),
    ("--trainer.enable_progress_bar false", "no progress bar"),
)


def fit_help() -> str:
    """The short ``reirl fit --help`` (the full LightningCLI list is ``--help-all``)."""
    from reirl_torch.cli.common import known_recipes
    from reirl_torch.cli.parsers import TRUST_HELP

    lines = [
        "usage: reirl fit [RECIPE | --config FILE.yaml] [--name RUN] [--trust MODULE] [--SECTION.OPTION VALUE ...]",
        "",
        "Fit a reward with RE-IRL (LightningCLI): theta, checkpoints and metrics in runs/fit/<name>/version_<k>/.",
        "",
        "recipes (reirl fit NAME reads recipes/NAME.yaml):",
        "  " + ", ".join(known_recipes()),
        "",
        "options:",
        "  RECIPE | --config FILE      a recipe name or a YAML file (LightningCLI config: model:, data:, trainer:)",
        "  --name RUN                  the run folder's name (default: the recipe's)",
        "  --trust MODULE              " + TRUST_HELP,
        "  --ckpt_path CKPT            resume an interrupted fit, or train a finished one further",
        "  --seed_everything SEED      the one seed (the data seed defaults to it)",
        "  --help-all                  every LightningCLI option with its type and default",
        "",
        "common overrides (any recipe entry can be set this way):",
        *[f"  {flag:<36} {text}" for flag, text in _COMMON],
        "",
        "what it prints: theta, then one verdict line, e.g.",
        "  fit: ok (bounded=True, attained=True, optimality_residual=2.8e-09 <= 1e-05 (converged), tilted_ess=...)",
        "  ok: theta maximizes the dual; ok, low ESS: it does, but the fitted distribution rests on few samples;",
        "  unbounded / unattained / unconverged: not a result, and the line says what to change.",
        "Then where it wrote, and `next:` the command to run after it.",
        "",
        "trust: only reirl_torch's classes load by default; a class_path from another module is refused before it is",
        "imported unless you trust it: --trust my_features (a module in the working folder or installed).",
        "",
        "examples:",
        "  reirl fit racetrack",
        "  reirl fit cartpole --model.features.init_args.degree 1 --data.num_demos 5",
        "  reirl fit --data.env gym:MountainCar-v0 --data.demos_path demos.npz --name mountaincar",
    ]
    return "\n".join(lines)
