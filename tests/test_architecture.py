"""Layering and lint are part of the build.

The core (src/fieldrig, except the commands and bench that compose parts) imports
no simulator, no driver and no vendor SDK (docs/adr/0001-layout-and-layers.md).
An AST walk rather than import-linter: fieldrig.sim and fieldrig.drivers live in
other folders through package-dir, which import-linter's graph cannot follow.
"""

import ast
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
CORE = REPO / "src" / "fieldrig"
COMPOSERS = {"commands", "bench", "cli.py", "__main__.py"}
FORBIDDEN = ("fieldrig.sim", "fieldrig.drivers", "fieldrig.commands", "fieldrig.cli",
             "fieldrig.bench", "metavision", "neuromorphic_drivers", "dv_processing")


def _imports(path: Path) -> list[tuple[int, str]]:
    package = ".".join(path.relative_to(REPO / "src").with_suffix("").parts[:-1])
    found = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            found += [(node.lineno, alias.name) for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                parent = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join([*parent, base]) if base else ".".join(parent)
            found += [(node.lineno, base)]
            found += [(node.lineno, f"{base}.{alias.name}") for alias in node.names]
    return found


def test_core_imports_no_sim_driver_or_vendor_sdk():
    offences = []
    for path in sorted(CORE.rglob("*.py")):
        if path.relative_to(CORE).parts[0] in COMPOSERS:
            continue
        for line, name in _imports(path):
            if any(name == f or name.startswith(f + ".") for f in FORBIDDEN):
                offences.append(f"{path.relative_to(REPO)}:{line} imports {name}")
    assert not offences, "\n".join(offences)


def test_ruff_clean():
    ruff = Path(sys.executable).parent / "ruff"
    ruff = str(ruff) if ruff.exists() else shutil.which("ruff")
    if not ruff:
        pytest.skip("ruff is not installed (it comes with the [dev] extra)")
    result = subprocess.run([ruff, "check", "--quiet", "."], cwd=REPO, capture_output=True, text=True)
    assert result.returncode == 0, result.stdout + result.stderr


def test_every_package_is_shipped():
    """A wheel ships only the packages pyproject lists (the editable install hides gaps)."""
    import tomllib

    config = tomllib.loads((REPO / "pyproject.toml").read_text())["tool"]["setuptools"]
    listed = set(config["packages"])
    roots = {name: REPO / path for name, path in config["package-dir"].items()}
    found = set()
    for name, root in roots.items():
        for init in root.rglob("__init__.py"):
            parts = init.parent.relative_to(root).parts
            found.add(".".join([name, *parts]))
    assert found == listed, f"unlisted: {sorted(found - listed)}, missing: {sorted(listed - found)}"


def test_the_readmes_test_command_is_what_ci_runs():
    """README: "this is exactly what `.ci/run` does"; .ci/run's last line is that command."""
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    readme = (root / "README.md").read_text()
    section = readme[readme.index("Run the tests"):]
    command = section.split("```")[1].strip()
    assert (root / ".ci" / "run").read_text().strip().splitlines()[-1] == command
