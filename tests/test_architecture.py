"""Layering: no module of slipgen reads another module's private (_underscore) names.

Walks every module's AST. A violation is `from x import _y` or `import x._y` (of any package:
private modules and names of other libraries break when they move), or an attribute access
`obj._name` on anything but self/cls whose name the module does not define itself (a private
attribute of an object of another module, e.g. prob._graph or solver._rates).
"""
import ast
from pathlib import Path

import slipgen

ROOT = Path(slipgen.__file__).parent


def _private(name: str) -> bool:
    return name.startswith("_") and not (name.startswith("__") and name.endswith("__"))


def _own_private_names(tree: ast.AST) -> set[str]:
    """Private names this module defines: functions, classes, module/class variables and
    attributes it assigns (self._x = ..., obj._x = ...)."""
    own = set()
    for node in ast.walk(tree):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
            own.add(node.name)
        elif isinstance(node, ast.Name) and isinstance(node.ctx, ast.Store):
            own.add(node.id)
        elif isinstance(node, ast.Attribute) and isinstance(node.ctx, ast.Store):
            if isinstance(node.value, ast.Name) and node.value.id in ("self", "cls"):
                own.add(node.attr)
        elif isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Attribute):
            own.add(node.target.attr)
    return {n for n in own if _private(n)}


def violations(source: str, rel: str) -> list[str]:
    tree = ast.parse(source, rel)
    own = _own_private_names(tree)
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom):
            mod = node.module or ""
            if any(_private(p) for p in mod.split(".")):
                out.append(f"{rel}:{node.lineno}: imports private module {mod}")
            out += [f"{rel}:{node.lineno}: imports private name {a.name} from {mod or '.'}"
                    for a in node.names if _private(a.name)]
        elif isinstance(node, ast.Import):
            out += [f"{rel}:{node.lineno}: imports private module {a.name}"
                    for a in node.names if any(_private(p) for p in a.name.split("."))]
        elif isinstance(node, ast.Attribute) and _private(node.attr):
            base = node.value
            if isinstance(base, ast.Name) and base.id in ("self", "cls"):
                continue
            if node.attr not in own:
                out.append(f"{rel}:{node.lineno}: reads {ast.unparse(node)} (private to "
                           "another module)")
    return out


def test_no_module_reads_another_modules_private_names():
    files = sorted(ROOT.rglob("*.py"))
    assert len(files) > 20
    found = [v for f in files for v in violations(f.read_text(), str(f.relative_to(ROOT.parent)))]
    assert not found, "\n".join(found)


def test_the_check_catches_what_it_should():
    src = ("from scipy.integrate._ivp import rk\nfrom .shooting import _x\n"
           "def g(prob, solver):\n    solver._rates = prob._graph\n"
           "class A:\n    def h(self, other):\n        self._own = 1\n"
           "        return self._own + other._own + other._theirs\n")
    text = "\n".join(violations(src, "probe.py"))
    assert "private module scipy.integrate._ivp" in text and "private name _x" in text
    assert "prob._graph" in text and "solver._rates" in text and "other._theirs" in text
    assert "self._own" not in text and "other._own" not in text     # its own class's name
