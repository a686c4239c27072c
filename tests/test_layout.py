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
MAX_LINES = 600


def _sources(*tops: str) -> list[Path]:
    out = []
    for top in tops:
        for path in sorted((ROOT / top).rglob("*.py")):
            rel = path.relative_to(ROOT).parts
            if "_generated" in rel or "__pycache__" in rel:
                continue
            out.append(path)
    return out


def _module(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _imports(path: Path) -> set[str]:
    """Absolute names of every project module that `path` imports (relative imports resolved)."""
    tree = ast.parse(path.read_text(), str(path))
    package = _module(path).split(".")
    if path.name != "__init__.py":
        package = package[:-1]
    found = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package[:len(package) - node.level + 1]
                name = ".".join(base + ([node.module] if node.module else []))
            else:
                name = node.module or ""
            found.add(name)
            found |= {f"{name}.{a.name}" for a in node.names}
    return {n for n in found if n.split(".")[0] in PROJECT}


def _violations(top: str, allowed) -> list[str]:
    return [f"{_module(p)} imports {name}" for p in _sources(top) for name in sorted(_imports(p))
            if not allowed(name)]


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


def test_live_controller_does_not_run_the_slot_model():
    tree = ast.parse((ROOT / "controller" / "live.py").read_text())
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
    code = ("import sys\n"
            "from controller.registry import resolve_policy\n"
            "from controller.evaluate import evaluate\n"
            "from controller.runner import run_episode\n"
            "from sitl.model.scenario import load\n"
            "resolve_policy('hg-maddpg', load('paper-fig9'))\n"
            "print(sorted(m for m in sys.modules if m.startswith(('controller.train', 'controller.recipe',"
            " 'controller.experiments'))))\n")
    assert _printed_by_a_fresh_interpreter(code) == "[]"


def test_the_command_line_starts_without_torch_scipy_or_the_dialect():
    """`rescue-ctl --help`, `scenario show|validate` and the command line's refusals of bad flags
    need the CLI module alone; torch, scipy and the generated MAVLink dialect come with the
    commands that use them."""
    code = ("import sys\n"
            "import controller.cli\n"
            "print(sorted({m.split('.')[0] for m in sys.modules} & {'torch', 'scipy', 'pybullet'}),"
            " 'mavlink_bridge.dialect' in sys.modules)\n")
    assert _printed_by_a_fresh_interpreter(code) == "[] False"


def test_no_product_file_over_the_limit():
    long = {str(p.relative_to(ROOT)): n for p in _sources(*PACKAGES)
            if (n := len(p.read_text().splitlines())) > MAX_LINES}
    assert long == {}


# Words describe the code, not who wrote it or in which piece of work: no mention of
# the work item or of the sitting it came from. The word is split so that this file
# does not match itself.
_WORDS = re.compile("ses" "sion|issue [0-9]", re.IGNORECASE)


@pytest.mark.parametrize("top", PACKAGES + ("research", "tests"))
def test_words_describe_the_code(top):
    files = [p for p in (ROOT / top).rglob("*") if p.is_file() and p.suffix in (".py", ".md", ".toml", ".txt")
             and "_generated" not in p.parts and "__pycache__" not in p.parts]
    hits = [f"{p.relative_to(ROOT)}:{i}: {line.strip()}" for p in files
            for i, line in enumerate(p.read_text().splitlines(), 1) if _WORDS.search(line)]
    assert hits == []


def test_readme_words():
    assert not _WORDS.search((ROOT / "README.md").read_text())


def test_research_is_apart_and_the_root_holds_no_ground_station_output():
    assert (ROOT / "research" / "README.md").is_file()
    assert not list(ROOT.glob("mav.*"))
    assert not (ROOT / "scripts" / "upload_square_mission.py").exists()
