"""The shape of the house: import direction between packages, file sizes, words, the root.

These rules keep each later change in one obvious place (DESIGN.md "Packages"):
`policies` and `mavlink_bridge` import nothing from the rest of the project,
`sitl.model` imports nothing outside itself, `sitl` never imports the controller, and
the live controller plans legs without running the slot model.
"""

from __future__ import annotations

import ast
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = ("controller", "sitl", "mavlink_bridge", "policies")
PROJECT = set(PACKAGES)
MAX_LINES = 500
LAYERS = {"decision": 0, "policy": 1, "learning": 2, "live": 2, "experiments": 3, "bench": 4, "cli": 5}
"""The controller's layers and their ranks (controller/__init__.py): a module imports its own
subpackage and lower ranks only; two layers of one rank never import each other."""


def _sources(*tops: str, root: Path = ROOT) -> list[Path]:
    out = []
    for top in tops:
        for path in sorted((root / top).rglob("*.py")):
            rel = path.relative_to(root).parts
            if "_generated" in rel or "__pycache__" in rel:
                continue
            out.append(path)
    return out


def _module(path: Path, root: Path = ROOT) -> str:
    parts = list(path.relative_to(root).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _imports(path: Path, root: Path = ROOT, project=PROJECT) -> set[str]:
    """Absolute names of every project module that `path` imports (relative imports resolved),
    function-level and TYPE_CHECKING imports included."""
    tree = ast.parse(path.read_text(), str(path))
    package = _module(path, root).split(".")
    if path.name != "__init__.py":
        package = package[:-1]
    found = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package[: len(package) - node.level + 1]
                name = ".".join(base + ([node.module] if node.module else []))
            else:
                name = node.module or ""
            found.add(name)
            found |= {f"{name}.{a.name}" for a in node.names}
    return {n for n in found if n.split(".")[0] in project}


def import_graph(root: Path = ROOT, tops=PACKAGES) -> dict[str, set[str]]:
    """Module → the project modules it imports. `from pkg import name` counts as an import of
    the module `pkg.name` where that is a module, else of `pkg` (the packages' `__init__` hold
    only their docstrings, so a package beside a module of its own adds no edge)."""
    files = _sources(*tops, root=root)
    modules = {_module(p, root) for p in files}
    graph = {}
    for p in files:
        names = {n for n in _imports(p, root, set(tops)) if n in modules}
        parents = {n.rpartition(".")[0] for n in names}  # `from pkg import mod` imports mod
        graph[_module(p, root)] = names - parents - {_module(p, root)}
    return graph


def find_cycle(graph: dict[str, set[str]]) -> list[str]:
    """One import cycle as [a, b, …, a], or [] when the graph has none (depth-first search)."""
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(node: str) -> list[str]:
        state[node] = 1
        stack.append(node)
        for nxt in sorted(graph.get(node, ())):
            if state.get(nxt) == 1:
                return stack[stack.index(nxt) :] + [nxt]
            if nxt not in state and (found := visit(nxt)):
                return found
        stack.pop()
        state[node] = 2
        return []

    for node in sorted(graph):
        if node not in state and (found := visit(node)):
            return found
    return []


def layer_violations(graph: dict[str, set[str]]) -> list[str]:
    """Imports between the controller's layers that go up or sideways."""

    def layer(module: str) -> str | None:
        parts = module.split(".")
        return parts[1] if parts[0] == "controller" and len(parts) > 1 else None

    bad = []
    for module, names in sorted(graph.items()):
        here = layer(module)
        for name in sorted(names):
            there = layer(name)
            if here is None or there is None or there == here:
                continue
            if here not in LAYERS or there not in LAYERS or LAYERS[there] >= LAYERS[here]:
                bad.append(f"{module} ({here}) imports {name} ({there})")
    return bad


def _violations(top: str, allowed) -> list[str]:
    return [f"{_module(p)} imports {name}" for p in _sources(top) for name in sorted(_imports(p)) if not allowed(name)]


def _within(prefix: str):
    return lambda name: name == prefix or name.startswith(prefix + ".")


def test_policies_import_nothing_from_the_project():
    assert _violations("policies", _within("policies")) == []


def test_mavlink_bridge_imports_nothing_from_the_project():
    assert _violations("mavlink_bridge", _within("mavlink_bridge")) == []


def test_sitl_model_imports_nothing_outside_itself():
    assert _violations("sitl/model", _within("sitl.model")) == []


def test_sitl_never_imports_the_controller_or_the_learners():
    assert _violations("sitl", lambda n: not (_within("controller")(n) or _within("policies")(n))) == []


def test_the_controller_has_no_import_cycle():
    assert find_cycle(import_graph()) == []


def test_the_controller_layers_import_only_downwards():
    assert layer_violations(import_graph()) == []


def test_a_deliberate_cycle_and_an_upward_import_are_found(tmp_path):
    """The checks above can fail: a function-level cycle and an upward import, added to a copy."""
    pkg = tmp_path / "controller"
    for sub in ("decision", "cli"):
        (pkg / sub).mkdir(parents=True)
        (pkg / sub / "__init__.py").write_text('"""A layer."""\n')
    (pkg / "__init__.py").write_text("")
    (pkg / "decision" / "a.py").write_text("def f():\n    from .b import g\n    return g\n")
    (pkg / "decision" / "b.py").write_text("from controller.decision import a\n")
    (pkg / "cli" / "c.py").write_text("from controller.decision.a import f\n")
    graph = import_graph(tmp_path, ("controller",))
    assert find_cycle(graph) == ["controller.decision.a", "controller.decision.b", "controller.decision.a"]
    assert layer_violations(graph) == []
    (pkg / "decision" / "b.py").write_text("def h():\n    from controller.cli import c\n")
    (pkg / "cli" / "c.py").write_text("")
    graph = import_graph(tmp_path, ("controller",))
    assert layer_violations(graph) == ["controller.decision.b (decision) imports controller.cli.c (cli)"]
    assert find_cycle(graph) == []


def test_the_controller_is_its_layers():
    """No module at the controller's top level; each layer's docstring says which layer it is."""
    top = sorted(p.name for p in (ROOT / "controller").glob("*.py"))
    assert top == ["__init__.py"]
    subpackages = sorted(p.parent.name for p in (ROOT / "controller").glob("*/__init__.py"))
    assert subpackages == sorted(LAYERS)
    for name, rank in LAYERS.items():
        doc = ast.get_docstring(ast.parse((ROOT / "controller" / name / "__init__.py").read_text())) or ""
        assert doc.startswith(f"Layer {rank}, "), name


def test_live_controller_does_not_run_the_slot_model():
    tree = ast.parse((ROOT / "controller" / "live" / "controller.py").read_text())
    names = {n.id for n in ast.walk(tree) if isinstance(n, ast.Name)}
    names |= {n.attr for n in ast.walk(tree) if isinstance(n, ast.Attribute)}
    names |= {a.name for n in ast.walk(tree) if isinstance(n, ast.ImportFrom) for a in n.names}
    assert "evaluate_slot" not in names


def _printed_by_a_fresh_interpreter(code: str) -> str:
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert out.returncode == 0, out.stderr[-2000:]
    return out.stdout.strip()


def test_inference_does_not_import_the_training_code():
    """Loading and running a shipped policy, evaluation and the live controller need no training loop."""
    code = (
        "import sys\n"
        "from controller.policy.registry import resolve_policy\n"
        "from controller.learning.evaluate import evaluate\n"
        "from controller.live.runner import run_episode\n"
        "from sitl.model.scenario import load\n"
        "resolve_policy('hg-maddpg', load('paper-fig9'))\n"
        "print(sorted(m for m in sys.modules if m.startswith(('controller.learning.train', 'controller.learning.recipe',"
        " 'controller.experiments'))))\n"
    )
    assert _printed_by_a_fresh_interpreter(code) == "[]"


def test_the_command_line_starts_without_torch_scipy_or_the_dialect():
    """`rescue-ctl --help`, `scenario show|validate` and the command line's refusals of bad flags
    need the CLI module alone; torch, scipy and the generated MAVLink dialect come with the
    commands that use them."""
    code = (
        "import sys\n"
        "import controller.cli.app\n"
        "print(sorted({m.split('.')[0] for m in sys.modules} & {'torch', 'scipy', 'pybullet'}),"
        " 'mavlink_bridge.dialect' in sys.modules)\n"
    )
    assert _printed_by_a_fresh_interpreter(code) == "[] False"


def test_no_product_file_over_the_limit():
    long = {
        str(p.relative_to(ROOT)): n for p in _sources(*PACKAGES) if (n := len(p.read_text().splitlines())) > MAX_LINES
    }
    assert long == {}


# Words describe the code, not who wrote it or in which piece of work: no mention of
# the work item or of the sitting it came from. The word is split so that this file
# does not match itself.
_WORDS = re.compile("ses" + "sion|issue [0-9]", re.IGNORECASE)


@pytest.mark.parametrize("top", PACKAGES + ("research", "tests"))
def test_words_describe_the_code(top):
    files = [
        p
        for p in (ROOT / top).rglob("*")
        if p.is_file()
        and p.suffix in (".py", ".md", ".toml", ".txt")
        and "_generated" not in p.parts
        and "__pycache__" not in p.parts
    ]
    hits = [
        f"{p.relative_to(ROOT)}:{i}: {line.strip()}"
        for p in files
        for i, line in enumerate(p.read_text().splitlines(), 1)
        if _WORDS.search(line)
    ]
    assert hits == []


def test_readme_words():
    assert not _WORDS.search((ROOT / "README.md").read_text())


def test_research_is_apart_and_the_root_holds_no_ground_station_output():
    assert (ROOT / "research" / "README.md").is_file()
    assert not list(ROOT.glob("mav.*"))
    assert not (ROOT / "scripts" / "upload_square_mission.py").exists()
