"""The package layering of docs/architecture.md holds: imports point one way, with no cycles."""
import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1] / "crowdgen"
#: docs/architecture.md, top to bottom: a package may import only packages before it here.
LAYERS = ("errors", "checked_npz", "datacheck", "fileio", "blas", "data", "face", "render", "mesh", "impression",
          "similarity", "validation", "reconstruct", "synthesis", "body", "export", "report", "recipe", "jobs", "studio",
          "cli")
COMMON = {"errors", "checked_npz", "datacheck", "fileio", "blas", "data"}


def package_of(module: str) -> str | None:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 and parts[0] == "crowdgen" else None


def imports() -> list[tuple[str, str, int, str]]:
    """(file relative to crowdgen/, its package, line, imported module) of every crowdgen import,
    at module level or inside functions."""
    out = []
    for path in sorted(ROOT.rglob("*.py")):
        rel = path.relative_to(ROOT)
        package = rel.parts[0].removesuffix(".py")
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("crowdgen"):
                out.append((str(rel), package, node.lineno, node.module))
            elif isinstance(node, ast.Import):
                out += [(str(rel), package, node.lineno, a.name) for a in node.names if a.name.startswith("crowdgen")]
    return out


def is_command_module(rel: str) -> bool:
    parts = Path(rel).with_suffix("").parts
    return parts[0] == "cli" or parts[-1] in ("cli", "__main__") or rel == "__init__.py"


def test_every_package_has_a_layer():
    packages = {p.name.removesuffix(".py") for p in ROOT.iterdir()
                if (p.is_dir() and (p / "__init__.py").exists()) or (p.suffix == ".py" and p.name != "__init__.py")}
    assert packages - {"__main__"} <= set(LAYERS), sorted(packages - set(LAYERS))


def test_no_import_points_up_the_layers():
    rank = {name: i for i, name in enumerate(LAYERS)}
    upward = [f"{rel}:{line} imports {module}" for rel, package, line, module in imports()
              if not is_command_module(rel) and (target := package_of(module)) is not None
              and target != package and rank.get(target, -1) > rank.get(package, len(LAYERS))]
    assert upward == []


def test_no_import_cycle_between_packages():
    edges: dict[str, set[str]] = {}
    for rel, package, _, module in imports():
        target = package_of(module)
        if target and target != package and not is_command_module(rel):
            edges.setdefault(package, set()).add(target)
    seen, stack, cycles = set(), [], []

    def visit(node):
        if node in stack:
            cycles.append(stack[stack.index(node):] + [node])
            return
        if node in seen:
            return
        seen.add(node)
        stack.append(node)
        for nxt in sorted(edges.get(node, ())):
            visit(nxt)
        stack.pop()

    for node in sorted(edges):
        visit(node)
    assert cycles == []


@pytest.mark.parametrize("common", sorted(COMMON - {"data"}))
def test_common_modules_import_only_common_ones(common):
    bad = [f"{rel}:{line} imports {module}" for rel, package, line, module in imports()
           if package == common and package_of(module) not in COMMON | {None}]
    assert bad == []
