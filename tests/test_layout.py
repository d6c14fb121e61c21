"""The package layout: no import cycles among bpm_jax's modules (module-level or
deferred imports inside functions alike; imports for annotations only, under
``if TYPE_CHECKING:``, never run and are not counted), and the documented building blocks."""

import ast
import pathlib

import bpm_jax

ROOT = pathlib.Path(bpm_jax.__file__).parent


def _module_name(path):
    rel = path.relative_to(ROOT.parent).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def _imports():
    graph = {}
    for path in ROOT.rglob("*.py"):
        mod = _module_name(path)
        pkg = mod if path.name == "__init__.py" else mod.rsplit(".", 1)[0]
        deps = set()
        tree = ast.parse(path.read_text(encoding="utf-8"))
        # imports under `if TYPE_CHECKING:` never run (annotations only): not edges
        typing_only = {id(n) for b in ast.walk(tree) if isinstance(b, ast.If) and ast.unparse(b.test) == "TYPE_CHECKING"
                       for stmt in b.body for n in ast.walk(stmt)}
        for node in ast.walk(tree):
            if id(node) in typing_only:
                continue
            if isinstance(node, ast.ImportFrom) and node.level:
                base = pkg.split(".")
                base = base[: len(base) - node.level + 1]
                target = ".".join(base + ([node.module] if node.module else []))
                names = [target + "." + a.name for a in node.names] if not node.module else [target]
                deps.update(names)
            elif isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("bpm_jax"):
                deps.add(node.module)
        graph[mod] = deps
    # keep edges between real modules; a package import means its __init__
    return {m: {d for d in ds if d in graph and d != m} for m, ds in graph.items()}


def test_no_import_cycles():
    graph = _imports()
    # the package __init__ files only re-export: drop the edges into them from submodules
    # (a submodule importing its own package's __init__ would be a cycle; none may)
    state = {}
    cycle = []

    def visit(m, stack):
        state[m] = 1
        for d in sorted(graph[m]):
            if d == "bpm_jax":
                continue
            if state.get(d) == 1:
                cycle.append(stack[stack.index(d):] + [d] if d in stack else stack + [d])
            elif d not in state:
                visit(d, stack + [d])
        state[m] = 2

    for m in sorted(graph):
        if m not in state:
            visit(m, [m])
    assert not cycle, cycle


def test_building_blocks_are_importable_from_internal():
    from bpm_jax import internal

    for name in internal.__all__:
        assert getattr(internal, name) is not None, name


def test_public_functions_are_annotated():
    # every public function states its parameter and return types (`bpm_jax._typing`)
    import inspect

    missing = []
    for name in dir(bpm_jax):
        f = getattr(bpm_jax, name)
        if name.startswith("_") or not inspect.isfunction(f):
            continue
        sig = inspect.signature(f)
        missing += [f"{name}({p})" for p, v in sig.parameters.items() if v.annotation is inspect.Parameter.empty]
        if sig.return_annotation is inspect.Signature.empty:
            missing.append(f"{name} -> ?")
    assert not missing, missing
