"""No import circles inside the packages, and shared code that imports no algorithm: every ``import``
statement of every module (those under ``if TYPE_CHECKING:`` and inside functions too, since a circle
hidden there is still a circle of ideas) is an edge; the graph of each package's modules must have no
cycle, and ``sb3_maml.common`` must import nothing from an algorithm's folder nor an env package."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("sb3_maml", "carml_envs", "meta_rl_envs", "carml_tools")
ENV_PACKAGES = ("carml_envs", "meta_rl_envs")


def module_name(path: Path) -> str:
    parts = path.relative_to(ROOT).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def import_graph(package: str) -> dict[str, set[str]]:
    """module -> the modules of ``package`` it imports (``from a import b`` names ``a.b`` when that is a
    module, else ``a``)."""
    files = {module_name(p): p for p in (ROOT / package).rglob("*.py")}
    graph: dict[str, set[str]] = {name: set() for name in files}
    for name, path in files.items():
        is_package = path.name == "__init__.py"
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            targets: list[str] = []
            if isinstance(node, ast.Import):
                targets = [alias.name for alias in node.names]
            elif isinstance(node, ast.ImportFrom):
                if node.level:  # relative: resolved against this module's package
                    base = name.split(".") if is_package else name.split(".")[:-1]
                    base = base[: len(base) - node.level + 1]
                    source = ".".join([*base, *([node.module] if node.module else [])])
                else:
                    source = node.module or ""
                targets = [
                    f"{source}.{a.name}" if f"{source}.{a.name}" in files else source for a in node.names
                ]
            graph[name] |= {t for t in targets if t in files and t != name}
    return graph


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan's algorithm)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []

    def visit(node: str) -> None:
        index[node] = low[node] = len(index)
        stack.append(node)
        on_stack.add(node)
        for succ in sorted(graph[node]):
            if succ not in index:
                visit(succ)
                low[node] = min(low[node], low[succ])
            elif succ in on_stack:
                low[node] = min(low[node], index[succ])
        if low[node] == index[node]:
            component = []
            while True:
                top = stack.pop()
                on_stack.discard(top)
                component.append(top)
                if top == node:
                    break
            if len(component) > 1:
                found.append(sorted(component))

    for node in sorted(graph):
        if node not in index:
            visit(node)
    return found


def test_the_cycle_finder_finds_a_two_module_circle_and_no_false_one():
    assert cycles({"a": {"b"}, "b": {"a"}, "c": {"a"}}) == [["a", "b"]]
    assert cycles({"a": {"b"}, "b": {"c"}, "c": set()}) == []


def test_the_graph_sees_imports_under_type_checking_and_inside_functions():
    graph = import_graph("sb3_maml")
    assert (
        "sb3_maml.common.policies" in graph["sb3_maml.common.mlp_plan"]
        or "sb3_maml.common.mlp_plan" in graph["sb3_maml.common.policies"]
    )
    assert "sb3_maml.maml" in graph["sb3_maml"]  # the package's __init__ re-exports MAML
    # a function-level import is an edge: the zoo launcher imports the registry inside register_maml
    assert "sb3_maml" in external_imports(ROOT / "carml_tools" / "zoo.py")


def external_imports(path: Path) -> set[str]:
    """Every module name an ``import`` statement of ``path`` names (absolute imports only)."""
    names: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            names |= {alias.name for alias in node.names}
        elif isinstance(node, ast.ImportFrom) and not node.level and node.module:
            names |= {node.module, *(f"{node.module}.{a.name}" for a in node.names)}
    return names


def algorithm_folders(package: Path) -> list[str]:
    """``package``'s subpackages other than ``common``: one per algorithm."""
    return sorted(
        f"{package.name}.{p.parent.name}" for p in package.glob("*/__init__.py") if p.parent.name != "common"
    )


def common_violations(package: Path) -> list[str]:
    """``module imports name`` for each import of ``package/common`` that reaches an algorithm's folder, the
    package's front (``sb3_maml``, ``sb3_maml.registry``, which import the algorithms) or an env package."""
    forbidden = (*algorithm_folders(package), f"{package.name}.registry", *ENV_PACKAGES)
    found = []
    for path in sorted((package / "common").rglob("*.py")):
        module = ".".join(path.relative_to(package.parent).with_suffix("").parts)
        for name in sorted(external_imports(path)):
            if name == package.name or any(name == f or name.startswith(f + ".") for f in forbidden):
                found.append(f"{module} imports {name}")
    return found


def test_every_algorithm_has_its_folder():
    assert {"sb3_maml.maml", "sb3_maml.promp", "sb3_maml.rl2"} <= set(algorithm_folders(ROOT / "sb3_maml"))


def test_common_imports_no_algorithm_and_no_env_package():
    assert common_violations(ROOT / "sb3_maml") == []


def test_the_common_check_sees_what_it_forbids(tmp_path):
    package = tmp_path / "sb3_maml"
    for folder in ("common", "maml"):
        (package / folder).mkdir(parents=True)
        (package / folder / "__init__.py").write_text("")
    (package / "common" / "ok.py").write_text("import numpy\nfrom sb3_maml.common import ok\n")
    (package / "common" / "bad.py").write_text(
        "def f():\n    from sb3_maml.maml.objective import MetaObjective\n    import carml_envs\n"
    )
    assert common_violations(package) == [
        "sb3_maml.common.bad imports carml_envs",
        "sb3_maml.common.bad imports sb3_maml.maml.objective",
        "sb3_maml.common.bad imports sb3_maml.maml.objective.MetaObjective",
    ]


@pytest.mark.parametrize("package", PACKAGES)
def test_no_import_circles(package):
    assert cycles(import_graph(package)) == []
