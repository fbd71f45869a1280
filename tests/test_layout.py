"""The package's shape: no module reaches into another's private names, functions stay short, and one lookup
(``families``) tells the learner families apart."""

import ast
import pathlib

import pytest

PACKAGE = pathlib.Path(__file__).resolve().parents[1] / "birl_jax"
MODULES = sorted(PACKAGE.rglob("*.py"))


def _module_name(path: pathlib.Path) -> str:
    parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


NAMED_TUPLE_API = ("_asdict", "_fields", "_field_defaults", "_make", "_replace")  # public, despite the underscore


def _private(name: str) -> bool:
    return name.startswith("_") and not name.startswith("__") and name not in NAMED_TUPLE_API


def _foreign_private_uses(source: str, own: str, name: str = "module") -> list[str]:
    """``from birl_jax.X import _name`` and ``module._name`` (``module`` an imported ``birl_jax`` module) in the
    ``source`` of module ``own``, other than its own names."""
    tree = ast.parse(source, name)
    modules, found = {}, []
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("birl_jax") \
                and node.module != own:
            for alias in node.names:
                if _private(alias.name):
                    found.append(f"{name}:{node.lineno} from {node.module} import {alias.name}")
                modules[alias.asname or alias.name] = f"{node.module}.{alias.name}"
        elif isinstance(node, ast.Import):
            for alias in node.names:
                if alias.name.startswith("birl_jax"):
                    modules[alias.asname or alias.name] = alias.name
    for node in ast.walk(tree):
        if isinstance(node, ast.Attribute) and _private(node.attr) and isinstance(node.value, ast.Name) \
                and node.value.id in modules and modules[node.value.id] != own:
            found.append(f"{name}:{node.lineno} {node.value.id}.{node.attr}")
    return found


def test_the_audit_finds_a_private_name_used_from_another_module():
    """The check below can fail: it sees both forms of reaching into another module, and not a module's own."""
    probe = "from birl_jax.sweep import _sync\nfrom birl_jax import sweep as base\nbase._machine()\n"
    assert len(_foreign_private_uses(probe, "birl_jax.probe")) == 2
    assert _foreign_private_uses("from birl_jax.sweep import _sync\n", "birl_jax.sweep") == []


@pytest.mark.parametrize("path", MODULES, ids=lambda p: str(p.relative_to(PACKAGE)))
def test_no_module_uses_another_module_s_private_names(path):
    assert _foreign_private_uses(path.read_text(), _module_name(path), path.name) == []


def test_no_function_is_over_50_lines():
    long = [f"{path.relative_to(PACKAGE)}:{node.lineno} {node.name} ({node.end_lineno - node.lineno + 1} lines)"
            for path in MODULES for node in ast.walk(ast.parse(path.read_text()))
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)) and node.end_lineno - node.lineno >= 50]
    assert long == []


def test_only_the_families_module_reads_a_sweep_s_kind_or_a_log_s_format():
    """The commands pick a family by ``families.family_of*``, never by sniffing metric names, a header's
    ``format`` or ``config["kind"]`` themselves."""
    readers = []
    for path in MODULES:
        if path.name == "families.py":
            continue
        for node in ast.walk(ast.parse(path.read_text())):
            key = None
            if isinstance(node, ast.Subscript) and isinstance(node.slice, ast.Constant):
                key = node.slice.value
            elif isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute) and node.func.attr == "get" \
                    and node.args and isinstance(node.args[0], ast.Constant):
                key = node.args[0].value
            own_reader = path.name == "session.py" or path.relative_to(PACKAGE).as_posix() == "signals/log.py"
            if key == "kind" or (key == "format" and not own_reader):  # a family's log reader checks its own
                readers.append(f"{path.relative_to(PACKAGE)}:{node.lineno}")
    assert readers == []


def test_value_iterations_live_in_mdp():
    """Every loop run to convergence (``lax.while_loop``: the value iterations) is ``birl_jax.mdp``'s."""
    loops = [f"{path.relative_to(PACKAGE)}:{node.lineno}" for path in MODULES if path.name != "mdp.py"
             for node in ast.walk(ast.parse(path.read_text()))
             if isinstance(node, ast.Attribute) and node.attr == "while_loop"]
    assert loops == []
