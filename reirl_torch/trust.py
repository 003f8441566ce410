"""Which modules a config, a command line or a file may name: one list, one spelling.

Nothing named in a YAML config, a command-line value or a checkpoint is imported or called unless it lives
in a module the user trusted explicitly. ``reirl_torch`` is always trusted; a user adds their own package

* on any command: ``--trust my_pkg`` (repeatable, or comma-separated: ``--trust my_pkg,other``), or
* for every command of a shell: ``REIRL_TRUSTED_MODULES=my_pkg,other`` (the same list, read the same way),
* from Python: ``trusted_modules=["my_pkg"]`` on the constructors and loaders.

A config or a checkpoint cannot trust anything itself (a ``model.trusted_modules`` in a YAML file or on the
command line that names a module not trusted by ``--trust`` / the variable is refused; a list saved in a
checkpoint is ignored). For ``reirl fit`` the check runs twice
before anything is built: a scan of the config files and command-line values for ``class_path`` entries
(:func:`check_fit_class_paths`, a one-line error naming the module and ``--trust``), and jsonargparse's own
import allowlist (:func:`parser_guard`: every import path the parser would import from a value must lie in
a trusted module, or it is refused before import). Lightning's own callbacks and its two local loggers
(CSV, TensorBoard) are allowed in ``trainer.callbacks`` / ``trainer.logger`` as well.

Example:
    >>> trusted_modules(["my_pkg"])
    ('reirl_torch', 'my_pkg')
    >>> is_trusted("my_pkg.features.Ring", ("reirl_torch", "my_pkg"))
    True
"""

from __future__ import annotations

import contextlib
import importlib
import importlib.abc
import importlib.util
import os
import sys
from collections.abc import Iterable, Iterator
from typing import Any

__all__ = [
    "TRUST_FLAG", "TRUSTED_ENV_VAR", "DEFAULT_TRUSTED_MODULES", "LIGHTNING_ALLOWED", "trusted_modules",
    "split_trust_values", "pop_trust_args", "trust_hint", "is_trusted", "check_class_paths", "collect_class_paths",
    "check_fit_class_paths", "parser_guard", "trusting", "import_trusted",
]

TRUST_FLAG = "--trust"
TRUSTED_ENV_VAR = "REIRL_TRUSTED_MODULES"
DEFAULT_TRUSTED_MODULES: tuple[str, ...] = ("reirl_torch",)
LIGHTNING_ALLOWED: tuple[str, ...] = (
    "lightning.pytorch.callbacks",
    "lightning.pytorch.loggers.CSVLogger",
    "lightning.pytorch.loggers.csv_logs.CSVLogger",
    "lightning.pytorch.loggers.TensorBoardLogger",
    "lightning.pytorch.loggers.tensorboard.TensorBoardLogger",
)
"""Import paths ``reirl fit`` allows in ``trainer.callbacks`` / ``trainer.logger`` without ``--trust``."""

_session: list[str] = []  # what --trust added for the command running now (see trusting)


def split_trust_values(values: Iterable[str] | str | None, name: str = TRUST_FLAG) -> list[str]:
    """``["a,b", "c"]`` -> ``["a", "b", "c"]``, each a dotted module name.

    Raises:
        ValueError: for a name that is not a dotted Python module name.
    """
    if values is None:
        return []
    if isinstance(values, str):
        values = [values]
    out: list[str] = []
    for v in values:
        for t in str(v).split(","):
            t = t.strip()
            if not t:
                continue
            if not all(part.isidentifier() for part in t.split(".")):
                raise ValueError(f"{name} {t!r} is not a module name; give a package, e.g. {name} my_features.")
            if t.split(".")[0] == "jsonargparse":
                raise ValueError(f"{name} {t!r}: jsonargparse decides what is trusted and cannot be trusted itself.")
            if t not in out:
                out.append(t)
    if name in (TRUST_FLAG, TRUSTED_ENV_VAR):  # trusted on a command line: importable from the working folder
        _serve_from_working_folder(out)
    return out


def trusted_modules(extra: Iterable[str] | None = None) -> tuple[str, ...]:
    """``reirl_torch`` + ``extra`` + what ``--trust`` gave this command + ``REIRL_TRUSTED_MODULES``."""
    out = list(DEFAULT_TRUSTED_MODULES)
    env = split_trust_values(os.environ.get(TRUSTED_ENV_VAR, ""), name=TRUSTED_ENV_VAR)
    for t in [*(extra or []), *_session, *env]:
        if t not in out:
            out.append(t)
    return tuple(out)


@contextlib.contextmanager
def trusting(modules: Iterable[str]) -> Iterator[tuple[str, ...]]:
    """Within the block, :func:`trusted_modules` includes ``modules`` (what ``--trust`` gave a command)."""
    added = [m for m in modules if m not in _session]
    _session.extend(added)
    _serve_from_working_folder(added)
    try:
        yield trusted_modules()
    finally:
        for m in added:
            _session.remove(m)


_local_names: set[str] = set()  # top-level modules trusted on the command line (see _WorkingFolderFinder)


class _WorkingFolderFinder(importlib.abc.MetaPathFinder):
    """Finds a module trusted on the command line (``--trust my_features``) in the working folder
    (``my_features.py`` or ``my_features/__init__.py``) when nothing on ``sys.path`` has it. Only those names are
    served, so no other file of the folder becomes importable, and an installed module of the same name still
    wins (this finder runs after the usual ones)."""

    def find_spec(self, fullname: str, path: Any = None, target: Any = None) -> Any:
        if "." in fullname or fullname not in _local_names:
            return None
        folder = os.getcwd()
        package = os.path.join(folder, fullname, "__init__.py")
        if os.path.isfile(package):
            return importlib.util.spec_from_file_location(fullname, package,
                                                          submodule_search_locations=[os.path.dirname(package)])
        module = os.path.join(folder, fullname + ".py")
        if os.path.isfile(module):
            return importlib.util.spec_from_file_location(fullname, module)
        return None


def _serve_from_working_folder(modules: Iterable[str]) -> None:
    _local_names.update(m.split(".")[0] for m in modules if m.split(".")[0] not in DEFAULT_TRUSTED_MODULES)
    if not any(isinstance(f, _WorkingFolderFinder) for f in sys.meta_path):
        sys.meta_path.append(_WorkingFolderFinder())


def pop_trust_args(argv: list[str]) -> tuple[list[str], list[str]]:
    """Remove every ``--trust X`` / ``--trust=X`` from ``argv``; returns ``(rest, modules)``.

    Raises:
        ValueError: for a ``--trust`` without a value.
    """
    rest, values = [], []
    i = 0
    while i < len(argv):
        a = argv[i]
        if a == TRUST_FLAG:
            if i + 1 >= len(argv) or argv[i + 1].startswith("-"):
                raise ValueError(f"{TRUST_FLAG} needs a module name, e.g. {TRUST_FLAG} my_features.")
            values.append(argv[i + 1])
            i += 2
            continue
        if a.startswith(TRUST_FLAG + "="):
            values.append(a.split("=", 1)[1])
        else:
            rest.append(a)
        i += 1
    return rest, split_trust_values(values)


def trust_hint(module_name: str) -> str:
    """The one way to trust ``module_name``'s package, as every message says it."""
    top = module_name.split(".")[0]
    return f"if you trust it, add {TRUST_FLAG} {top} to the command (or set {TRUSTED_ENV_VAR}={top})"


def is_trusted(path: str, trusted: Iterable[str]) -> bool:
    """Whether the dotted ``path`` is a trusted entry or lies under one."""
    return any(path == t or path.startswith(t + ".") for t in trusted)


def check_class_paths(paths: Iterable[Any], trusted: Iterable[str], where: str) -> None:
    """Refuse any class path outside ``trusted``; nothing is imported.

    Raises:
        ValueError: naming the path, where it was found and how to trust its module.
    """
    trusted = tuple(trusted)
    for path in paths:
        if not isinstance(path, str) or "." not in path or not all(p.isidentifier() for p in path.split(".")):
            raise ValueError(f"{where}: class_path {path!r} must be a dotted 'module.Class' string.")
        if not is_trusted(path, trusted):
            module = path.rpartition(".")[0]
            raise ValueError(
                f"{where} names {path!r} from module {module!r}, outside the trusted modules {list(trusted)}; "
                f"nothing was imported. {trust_hint(module)[0].upper()}{trust_hint(module)[1:]}."
            )


def import_trusted(path: str, trusted: Iterable[str], where: str) -> Any:
    """The object ``path`` (``"module.Class"``) names, imported only when it is trusted by its *home*.

    The dotted path must lie under a trusted module (checked before anything is imported), walk from a
    module to its attribute without passing through another module (``reirl_torch.trust.os.system`` is
    refused), and the object's own ``__module__`` must be trusted: a trusted module that re-exports a
    class of another package (``from torchrl.envs import StepCounter``) does not make that class trusted.

    Raises:
        ValueError: naming the path, the module it really comes from and ``--trust``.

    Example:
        >>> import_trusted("reirl_torch.policies.UniformPolicy", ("reirl_torch",), "example").__name__
        'UniformPolicy'
    """
    trusted = tuple(trusted)
    check_class_paths([path], trusted, where)
    parts = path.split(".")
    module = None
    for k in range(len(parts) - 1, 0, -1):
        name = ".".join(parts[:k])
        try:
            module = importlib.import_module(name)
        except ModuleNotFoundError as e:
            if e.name is not None and (name == e.name or name.startswith(e.name + ".")):
                continue  # not a module: the attribute walk starts higher up
            raise ValueError(f"{where}: {path!r}: module {name!r} cannot be imported ({e}).") from None
        break
    if module is None:
        raise ValueError(f"{where}: {path!r} names no importable module; give 'module.Class'.")
    obj: Any = module
    for i, attr in enumerate(parts[k:], start=k):
        if not hasattr(obj, attr):
            raise ValueError(f"{where}: {path!r}: {'.'.join(parts[:i])} has no attribute {attr!r}.")
        obj = getattr(obj, attr)
        if isinstance(obj, type(sys)):
            raise ValueError(f"{where} reaches module {obj.__name__!r} through {path!r}: a class path names a class "
                             f"defined in a trusted module, not an attribute of a module it imports; nothing was built.")
    home = getattr(obj, "__module__", None)
    qualname = getattr(obj, "__qualname__", parts[-1])
    if not isinstance(home, str) or not is_trusted(f"{home}.{qualname}", trusted):
        shown = home if isinstance(home, str) else "no module"
        raise ValueError(
            f"{where} names {path!r}, which is defined in {shown!r}, outside the trusted modules {list(trusted)} "
            f"(a trusted module that imports it does not make it trusted); nothing was built. "
            f"{trust_hint(shown)[0].upper()}{trust_hint(shown)[1:]}.")
    return obj


def collect_class_paths(obj: Any, _seen: set | None = None) -> list[str]:
    """Every ``class_path`` value in a nested structure of dicts and lists (YAML / JSON), importing nothing
    (a value shared through YAML aliases is visited once)."""
    seen = set() if _seen is None else _seen
    out: list[Any] = []
    if isinstance(obj, (dict, list, tuple)):
        if id(obj) in seen:
            return out
        seen.add(id(obj))
    if isinstance(obj, dict):
        for k, v in obj.items():
            if k == "class_path":
                out.append(v)
            else:
                out += collect_class_paths(v, seen)
    elif isinstance(obj, (list, tuple)):
        for v in obj:
            out += collect_class_paths(v, seen)
    return out


# fit arguments whose plain string value names a class (jsonargparse resolves it as an import path)
_CLASS_VALUED = ("trainer.callbacks", "trainer.logger", "trainer.plugins", "trainer.strategy", "trainer.accelerator",
                 "trainer.profiler", "optimizer", "lr_scheduler", "data.sampling_policy", "data.baseline", "model.features")


def _load_yaml(text: str, where: str = "a command-line value") -> Any:
    import yaml

    try:
        value = yaml.safe_load(text)
    except yaml.YAMLError:
        return text
    _check_acyclic(value, where)
    return value


def _check_acyclic(obj: Any, where: str, _path: frozenset = frozenset(), _done: set | None = None) -> None:
    """YAML aliases can make a structure contain itself; such a config is refused (nothing could walk it).
    Each shared value is visited once, so an alias "bomb" costs linear time here."""
    done = set() if _done is None else _done
    if isinstance(obj, (dict, list)) and id(obj) not in done:
        if id(obj) in _path:
            from reirl_torch.errors import UserError

            raise UserError(f"{where} contains itself (a YAML alias '*name' inside the value it names); write the "
                            "value out instead of aliasing it.")
        for v in obj.values() if isinstance(obj, dict) else obj:
            _check_acyclic(v, where, _path | {id(obj)}, done)
        done.add(id(obj))


def _check_config_trust(value: Any, trusted: tuple[str, ...], where: str) -> None:
    """A ``model.trusted_modules`` in a config (e.g. the ``config.yaml`` a fit saved) may only repeat what the
    user trusts already: it never adds a module."""
    if value is None:
        return
    names = value if isinstance(value, list) else [value]
    for t in names:
        if not (isinstance(t, str) and t in trusted):
            raise ValueError(
                f"{where} sets model.trusted_modules to {value!r}: a config or argument cannot trust a module "
                f"({t!r} is not trusted); remove it and {trust_hint(str(t))}.")


def check_fit_class_paths(argv: list[str], trusted: Iterable[str]) -> None:
    """See :func:`_scan_fit_class_paths`; a value nested too deeply to walk is refused in one line."""
    try:
        _scan_fit_class_paths(argv, trusted)
    except RecursionError:
        from reirl_torch.errors import UserError

        raise UserError("a config or command-line value is nested too deeply to check (hundreds of levels); "
                        "write it flat.") from None


def _scan_fit_class_paths(argv: list[str], trusted: Iterable[str]) -> None:
    """``reirl fit``'s scan, before the parser runs: every ``class_path`` in the ``--config`` files and in the
    command-line values (and every class-valued argument given as a plain dotted name) lies in ``trusted``
    (or :data:`LIGHTNING_ALLOWED`); a ``model.trusted_modules`` in a config or argument adds no module.

    Raises:
        ValueError: one line naming the entry and ``--trust``.
    """
    from pathlib import Path

    allowed = (*tuple(trusted), *LIGHTNING_ALLOWED)
    shown = tuple(trusted)
    i = 0
    argv = list(argv)
    for j, a in enumerate(argv):  # LightningCLI's short form of --config: -c FILE, -c=FILE, -cFILE
        if a == "-c":
            argv[j] = "--config"
        elif a.startswith("-c") and not a.startswith("--"):
            argv[j] = "--config=" + a[2:].removeprefix("=")
    while i < len(argv):
        a = argv[i]
        if not a.startswith("--"):
            i += 1
            continue
        if "=" in a:
            key, value = a[2:].split("=", 1)
            i += 1
        elif i + 1 < len(argv) and not argv[i + 1].startswith("--"):
            key, value = a[2:], argv[i + 1]
            i += 2
        else:
            i += 1
            continue
        key = key.removesuffix("+")
        if key == "config":
            p = Path(value)
            text = p.read_text() if p.is_file() else value
            where = f"config {value}" if p.is_file() else "--config"
            cfg = _load_yaml(text, where)
            _check_config_trust(_get(cfg, "model.trusted_modules"), shown, where)
            _check(collect_class_paths(cfg), allowed, shown, where)
            for dotted in _CLASS_VALUED:  # plain dotted names where a class is expected
                _check(_plain_names(_get(cfg, dotted)), allowed, shown, f"{where} ({dotted})")
            for section in _PARSER_BUILT:  # callables named in the init_args the parser will build
                _check(_import_like_strings(_get(cfg, section)), allowed, shown, f"{where} ({section})")
            continue
        key = key.removeprefix("fit.")
        parsed = _load_yaml(value)
        where = f"--{key}"
        if key == "model.trusted_modules":
            _check_config_trust(parsed, shown, where)
        elif key == "model":
            _check_config_trust(_get({"model": parsed}, "model.trusted_modules"), shown, where)
        if key.endswith(".class_path") or key == "class_path":
            _check([value], allowed, shown, where)
        elif key in _CLASS_VALUED:
            _check(_plain_names(parsed), allowed, shown, where)
        _check(collect_class_paths(parsed), allowed, shown, where)
        if key.split(".")[0] in _PARSER_BUILT:
            if isinstance(parsed, str) and any(key.startswith(c + ".") for c in _CLASS_VALUED):
                _check(_import_like_strings({"init_args": {"v": parsed}}), allowed, shown, where)
            _check(_import_like_strings(parsed if isinstance(parsed, (dict, list)) else {}), allowed, shown, where)


_PARSER_BUILT = ("trainer", "optimizer", "lr_scheduler")  # sections whose class specs the parser instantiates


def _import_like_strings(obj: Any, _seen: set | None = None) -> list[str]:
    """Strings inside ``init_args`` that name an importable module's attribute (``os.system``): the parser
    resolves such a value of a ``Callable``-typed argument by importing it. Only top-level modules are
    located (``find_spec``: nothing runs)."""
    import importlib.util
    import re

    out: list[str] = []
    seen = set() if _seen is None else _seen
    if isinstance(obj, (dict, list)):
        if id(obj) in seen:
            return out
        seen.add(id(obj))
    if isinstance(obj, dict):
        for k, v in obj.items():
            if k in ("init_args", "dict_kwargs"):  # dict_kwargs: jsonargparse's extra **kwargs of a class
                for s in _strings(v, set()):
                    if re.fullmatch(r"[A-Za-z_]\w*(\.[A-Za-z_]\w*)+", s):
                        try:
                            found = importlib.util.find_spec(s.split(".")[0]) is not None
                        except (ImportError, ValueError):
                            found = False
                        if found:
                            out.append(s)
            out += _import_like_strings(v, seen)
    elif isinstance(obj, list):
        for v in obj:
            out += _import_like_strings(v, seen)
    return out


def _strings(obj: Any, seen: set) -> list[str]:
    if isinstance(obj, str):
        return [obj]
    if not isinstance(obj, (dict, list)) or id(obj) in seen:
        return []
    seen.add(id(obj))
    values = obj.values() if isinstance(obj, dict) else obj
    return [s for v in values for s in _strings(v, seen)]


def _get(cfg: Any, dotted: str) -> Any:
    if isinstance(cfg, dict) and isinstance(cfg.get("fit"), dict):
        cfg = cfg["fit"]
    for part in dotted.split("."):
        if not isinstance(cfg, dict):
            return None
        cfg = cfg.get(part)
    return cfg


def _plain_names(value: Any) -> list[str]:
    values = value if isinstance(value, list) else [value]
    return [v for v in values if isinstance(v, str) and "." in v]


def _check(paths: list[Any], allowed: tuple[str, ...], shown: tuple[str, ...], where: str) -> None:
    for path in paths:
        if isinstance(path, str) and path.isidentifier():
            continue  # (a bare class name is resolved by the parser among already imported subclasses)
        if isinstance(path, str) and is_trusted(path, allowed):
            _check_home(path, allowed, where)
            continue
        check_class_paths([path], shown, where)


def _check_home(path: str, allowed: tuple[str, ...], where: str) -> None:
    """A path under a trusted module is followed to the object's own module (:func:`import_trusted`: only
    trusted modules are imported). A path that does not resolve is left to the parser, which reports it."""
    try:
        import_trusted(path, allowed, where)
    except ValueError as e:
        if "outside the trusted modules" in str(e) or "reaches module" in str(e):
            raise
    except Exception:  # noqa: BLE001 - a trusted module that fails to import: the parser says so
        pass


@contextlib.contextmanager
def parser_guard(trusted: Iterable[str]) -> Iterator[None]:
    """While the block runs, jsonargparse imports an import path *given as a value* (a ``class_path``, a
    callable, a type) only when it lies in ``trusted`` or :data:`LIGHTNING_ALLOWED`; anything else is
    refused before it is imported (jsonargparse's ``import_path_denylist=["*"]`` with an allowlist). Paths
    from code (type annotations, defaults) are not affected."""
    from jsonargparse import set_parsing_settings
    from jsonargparse._common import parsing_settings

    names = ("import_path_verdicts", "import_paths_enforced", "instantiate_subclass_spec_in_any")
    before = {k: parsing_settings.get(k) for k in names}
    allow = [t for t in (*tuple(trusted), *LIGHTNING_ALLOWED) if t.split(".")[0] != "jsonargparse"]
    # a class_path given to an ``Any``-typed argument stays a plain dict (built later by our checked
    # factories, which build only classes of trusted modules), never instantiated by the parser
    set_parsing_settings(import_path_denylist=["*"], import_path_allowlist=allow, instantiate_subclass_spec_in_any=False)
    try:
        yield
    finally:
        for k, v in before.items():
            parsing_settings[k] = v
