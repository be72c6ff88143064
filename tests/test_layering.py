"""Layering of the library: no simulator under ``mopa_rl`` (outside ``mopa_rl.envs``) and no import
cycle between its modules."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_the_library_imports_no_simulator() -> None:
    """Models, data, training, online, evaluation and analysis import without ManiSkill and
    SAPIEN: only the code that builds envs (``mopa_rl.envs``, on demand) loads the simulator."""
    code = (
        "import sys\n"
        "import mopa_rl.models, mopa_rl.data, mopa_rl.train, mopa_rl.online, mopa_rl.eval\n"
        "import mopa_rl.analysis, mopa_rl.objectives, mopa_rl.checkpoints\n"
        "print(sorted(m for m in ('mani_skill', 'sapien') if m in sys.modules))\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True, timeout=300
    )
    assert out.stdout.strip() == "[]", out.stdout + out.stderr


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _runtime_imports(path: Path, name: str) -> set[str]:
    """``mopa_rl`` modules that ``path`` imports at run time (``if TYPE_CHECKING:`` left out), at
    module level or inside functions."""
    tree = ast.parse(path.read_text())
    skipped: set[int] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test):
            skipped.update(id(n) for b in node.body for n in ast.walk(b))
    package = name.split(".") if path.name == "__init__.py" else name.split(".")[:-1]
    found: set[str] = set()
    for node in ast.walk(tree):
        if id(node) in skipped or not isinstance(node, ast.ImportFrom):
            continue
        if node.level:
            base = package[: len(package) - node.level + 1]
            target = ".".join(base + ([node.module] if node.module else []))
        else:
            target = node.module or ""
        if target.startswith("mopa_rl"):
            found.add(target)
    return found


def test_no_import_cycle_between_library_modules() -> None:
    files = [p for p in (ROOT / "mopa_rl").rglob("*.py")]
    graph = {_module_name(p): _runtime_imports(p, _module_name(p)) for p in files}
    # A package's __init__ re-exports its modules: an edge into a package is not a cycle back.
    modules = {m for m in graph if not (ROOT / m.replace(".", "/") / "__init__.py").is_file()}
    edges = {m: {d for d in graph[m] if d in modules and d != m} for m in modules}
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(m: str) -> None:
        state[m] = 1
        stack.append(m)
        for d in sorted(edges[m]):
            if state.get(d) == 1:
                cycle = [*stack[stack.index(d) :], d]
                raise AssertionError("import cycle: " + " -> ".join(cycle))
            if d not in state:
                visit(d)
        stack.pop()
        state[m] = 2

    for m in sorted(modules):
        if m not in state:
            visit(m)
