"""The floor plan of ``reirl_torch/``: every module sits in one layer, imports only from its own layer or
the layers below, and no chain of imports comes back to where it started.

:data:`LAYERS` is the one map of the layers (``docs/architecture.md`` describes each one). Every import
counts, at any depth (module level, inside functions, ``from . import x``); only imports under
``if TYPE_CHECKING:`` are exempt, since they never run. A package's ``__init__`` is a module of its own (the
package's public face): ``reirl_torch.ppo`` (the facade, recovery included) sits above
``reirl_torch.ppo.loop`` (the trainer the adaptive rounds use).
"""

from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
PACKAGE = "reirl_torch"

LAYERS: list[tuple[str, tuple[str, ...]]] = [
    # (layer, modules): bottom first. An entry names a module and, for a package, everything in it that no
    # longer entry names (the longest entry wins); the root package ``reirl_torch`` names only itself.
    ("foundation", (
        "reirl_torch.errors", "reirl_torch.keys", "reirl_torch.resources", "reirl_torch.trust",
        "reirl_torch.seeding", "reirl_torch.rounds", "reirl_torch.envs.registry", "reirl_torch.runs",
        "reirl_torch.tensordict_shim",
    )),
    ("validation", ("reirl_torch.validation", "reirl_torch.checkpoints")),
    ("core", (
        "reirl_torch.objectives.functional", "reirl_torch.objectives.counts", "reirl_torch.objectives.hoeffding",
        "reirl_torch.objectives.logmeanexp", "reirl_torch.objectives.distributed",
        "reirl_torch.objectives.diagnostics", "reirl_torch.envs.model", "reirl_torch.planning",
        "reirl_torch.policies", "reirl_torch.reward_metrics", "reirl_torch.reward_verdict",
    )),
    ("data and features", (
        "reirl_torch.data", "reirl_torch.trajectory_files", "reirl_torch.features", "reirl_torch.rewards",
        "reirl_torch.controls",
    )),
    ("envs", (
        "reirl_torch.envs", "reirl_torch.ppo.networks", "reirl_torch.ppo.transform", "reirl_torch.ppo.loop",
        "reirl_torch.ppo.evaluate", "reirl_torch.ppo.rollout", "reirl_torch.ppo.update",
    )),
    ("collection and weights", (
        "reirl_torch.collection", "reirl_torch.protocol", "reirl_torch.tabular_eval", "reirl_torch.interop",
        "reirl_torch.adaptive", "reirl_torch.baselines", "reirl_torch.samplers", "reirl_torch.demo_files",
    )),
    ("loss and fit", (
        "reirl_torch.objectives", "reirl_torch.optimizers", "reirl_torch.proximal", "reirl_torch.fit",
        "reirl_torch.held_out", "reirl_torch.selection",
    )),
    ("lightning adapters", ("reirl_torch.lightning",)),
    ("recovery and evaluation", (
        "reirl_torch.ppo", "reirl_torch.evaluation", "reirl_torch.reward_stability", "reirl_torch.reward_report",
    )),
    ("applications", ("reirl_torch.reproduce", "reirl_torch.cli", "reirl_torch")),
]
LAYER_NAMES = [name for name, _ in LAYERS]


def module_files(root: Path = ROOT) -> dict[str, tuple[Path, bool]]:
    """Dotted module name -> (file, is a package ``__init__``), for every ``.py`` file of the package."""
    out: dict[str, tuple[Path, bool]] = {}
    for path in sorted((root / PACKAGE).rglob("*.py")):
        parts = list(path.relative_to(root).with_suffix("").parts)
        is_package = parts[-1] == "__init__"
        if is_package:
            parts = parts[:-1]
        out[".".join(parts)] = (path, is_package)
    return out


def _type_checking_nodes(tree: ast.AST) -> set[int]:
    skip: set[int] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test):
            for stmt in node.body:
                skip.update(id(n) for n in ast.walk(stmt))
    return skip


def imports_of(module: str, path: Path, is_package: bool, modules: dict) -> list[tuple[str, int, str]]:
    """(imported module, line, source text) for every import of ``reirl_torch`` in ``path``, at any depth.

    ``from a import b`` imports ``a.b`` when that is a module, else ``a``; ``import a.b.c`` imports ``a.b.c``.
    """

    def resolve(name: str) -> str | None:
        parts = name.split(".")
        while parts:
            if ".".join(parts) in modules:
                return ".".join(parts)
            parts.pop()
        return None

    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    skip = _type_checking_nodes(tree)
    found: list[tuple[str, int, str]] = []
    for node in ast.walk(tree):
        if id(node) in skip:
            continue
        if isinstance(node, ast.Import):
            names = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = module.split(".") if is_package else module.split(".")[:-1]
                base = base[: len(base) - (node.level - 1)]
                source = ".".join(base + ([node.module] if node.module else []))
            else:
                source = node.module or ""
            names = [f"{source}.{alias.name}" for alias in node.names]
        else:
            continue
        for name in names:
            if name.split(".")[0] != PACKAGE:
                continue
            target = resolve(name)
            if target is not None and target != module:
                found.append((target, node.lineno, ast.unparse(node)))
    return found


def layer_of(module: str) -> int | None:
    """The index in :data:`LAYERS` of ``module`` (the longest matching entry), or None."""
    best: tuple[int, int] | None = None
    for i, (_, entries) in enumerate(LAYERS):
        for entry in entries:
            hit = module == entry or (entry != PACKAGE and module.startswith(entry + "."))
            if hit and (best is None or len(entry) > best[1]):
                best = (i, len(entry))
    return None if best is None else best[0]


def import_graph(root: Path = ROOT) -> dict[str, list[tuple[str, int, str]]]:
    modules = module_files(root)
    return {m: imports_of(m, p, pkg, modules) for m, (p, pkg) in modules.items()}


def find_cycle(graph: dict[str, list[tuple[str, int, str]]]) -> list[str] | None:
    """One import circle as ``[a, b, ..., a]``, or None (depth-first search, deterministic order)."""
    state: dict[str, int] = {}  # 1: on the current path, 2: done
    path: list[str] = []

    def visit(m: str) -> list[str] | None:
        state[m] = 1
        path.append(m)
        for target, _, _ in sorted(graph.get(m, [])):
            if state.get(target) == 1:
                return path[path.index(target):] + [target]
            if target not in state:
                found = visit(target)
                if found:
                    return found
        path.pop()
        state[m] = 2
        return None

    for m in sorted(graph):
        if m not in state:
            found = visit(m)
            if found:
                return found
    return None


def upward_imports(graph: dict[str, list[tuple[str, int, str]]]) -> list[str]:
    bad = []
    for m, imports in sorted(graph.items()):
        for target, line, text in imports:
            lm, lt = layer_of(m), layer_of(target)
            if lm is not None and lt is not None and lt > lm:
                bad.append(f"{m} (layer {LAYER_NAMES[lm]!r}) line {line}: `{text}` imports {target} "
                           f"(layer {LAYER_NAMES[lt]!r}, above it)")
    return bad


def test_every_module_has_a_layer():
    missing = [m for m in module_files() if layer_of(m) is None]
    assert not missing, f"modules with no layer: {missing}; add each to LAYERS in tests/test_architecture.py " \
                        "and to docs/architecture.md"


def test_no_import_goes_up_a_layer():
    bad = upward_imports(import_graph())
    assert not bad, "imports from a lower layer to a higher one (move the code down, or pass it in):\n" + "\n".join(bad)


def test_no_import_circle():
    cycle = find_cycle(import_graph())
    assert cycle is None, "import circle: " + " -> ".join(cycle)


DOC = ROOT / "docs" / "architecture.md"


def doc_sections(text: str) -> dict[str, str]:
    """``## <heading>`` (lower case, numbering dropped) -> the text of its section, up to the next ``##``."""
    parts = re.split(r"^##\s+(.+)$", text, flags=re.M)
    return {re.sub(r"^\d+\.?\s*", "", h).strip().lower(): body for h, body in zip(parts[1::2], parts[2::2])}


def documented_modules(section: str, modules) -> set[str]:
    """The modules a section names in backticks, as ``reirl_torch.x.y`` or ``x.y`` (``reirl_torch`` itself too)."""
    named = set()
    for token in re.findall(r"`([A-Za-z_][\w.]*)`", section):
        full = token if token == PACKAGE or token.startswith(PACKAGE + ".") else f"{PACKAGE}.{token}"
        if full in modules:
            named.add(full)
    return named


def layer_doc_problems(text: str, modules) -> list[str]:
    """What docs/architecture.md leaves out of :data:`LAYERS`: a layer with no section, an entry of a layer that its
    section does not name (a section may still name modules of other layers, as the prose needs)."""
    sections = doc_sections(text)
    problems = []
    for layer, entries in LAYERS:
        if layer not in sections:
            problems.append(f"no section '## {layer}'")
            continue
        named = documented_modules(sections[layer], modules)
        problems += [f"'## {layer}' does not name `{e.removeprefix(PACKAGE + '.') if e != PACKAGE else e}`"
                     for e in entries if e not in named and e in modules]
    return problems


def test_the_layers_are_described_in_the_docs():
    text = DOC.read_text(encoding="utf-8")
    headings = {h.strip().lower() for h in re.findall(r"^#+\s*\d*\.?\s*(.+)$", text, flags=re.M)}
    missing = [name for name in LAYER_NAMES if name not in headings]
    assert not missing, f"docs/architecture.md has no section for the layers {missing}"


def test_every_module_is_in_a_documented_layer():
    """Every module has a layer (above), and each LAYERS entry (a module, or a package with what it holds) is named
    in its layer's section of docs/architecture.md: a new module is placed and described in the same change."""
    problems = layer_doc_problems(DOC.read_text(encoding="utf-8"), module_files())
    assert not problems, "docs/architecture.md and LAYERS disagree (fix the doc's section, or LAYERS):\n" + \
        "\n".join(problems)


def test_the_doc_checker_sees_a_missing_module_and_a_missing_section():
    modules = module_files()
    text = DOC.read_text(encoding="utf-8")
    sections = doc_sections(text)
    assert "foundation" in sections and "reirl_torch.keys" in documented_modules(sections["foundation"], modules)
    without_keys = text.replace("`keys`", "keys")
    assert "'## foundation' does not name `keys`" in layer_doc_problems(without_keys, modules)
    assert "no section '## foundation'" in layer_doc_problems(text.replace("## foundation", "## base"), modules)


# The checker itself must see what it is meant to see: a circle through a function-local import, a relative
# import and an upward import are each caught in a small package written for the test.
def _write(root: Path, files: dict[str, str]) -> None:
    for rel, text in files.items():
        p = root / PACKAGE / rel
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text(text)


def test_the_checker_sees_function_local_and_relative_imports(tmp_path):
    _write(tmp_path, {
        "__init__.py": "",
        "keys.py": "def f():\n    from reirl_torch import cli\n",
        "cli.py": "from . import keys\n",
        "validation.py": "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from reirl_torch import cli\n",
    })
    graph = import_graph(tmp_path)
    assert ("reirl_torch.cli", 2, "from reirl_torch import cli") in graph["reirl_torch.keys"]
    assert [t for t, _, _ in graph["reirl_torch.cli"]] == ["reirl_torch.keys"]
    assert graph["reirl_torch.validation"] == []  # TYPE_CHECKING only
    assert find_cycle(graph) == ["reirl_torch.cli", "reirl_torch.keys", "reirl_torch.cli"]
    (bad,) = upward_imports(graph)
    assert bad.startswith("reirl_torch.keys (layer 'foundation') line 2") and "reirl_torch.cli" in bad


@pytest.mark.parametrize("module, layer", [
    ("reirl_torch.ppo.loop", "envs"), ("reirl_torch.ppo.recover", "recovery and evaluation"),
    ("reirl_torch.ppo", "recovery and evaluation"), ("reirl_torch", "applications"),
    ("reirl_torch.envs.registry", "foundation"), ("reirl_torch.envs.racetrack", "envs"),
])
def test_layer_of_takes_the_longest_entry(module, layer):
    assert LAYER_NAMES[layer_of(module)] == layer
