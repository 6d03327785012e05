"""The code's shape (issue 35): no import loops, layers by import, file sizes, a layout
table that names every module. Read with ``ast`` from the source: nothing is imported.

Every import statement of a file counts, wherever it stands: at module level, under
``if TYPE_CHECKING:`` and inside functions (lazy). A lazy import defers the cost of a
dependency, not the dependency, and a type-only one is a dependency of the design: so
counting them keeps a loop from being hidden by moving one of its imports into a
function or under TYPE_CHECKING.
"""

from __future__ import annotations

import ast
import os
import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("jgsmc", "tuning")
MAX_LINES = 500
# The first line of a module allowed to be longer than MAX_LINES says why.
LONG_MARK = "# Longer than 500 lines: "


def module_name(path: Path, root: Path = ROOT) -> str:
    parts = path.relative_to(root).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def modules(root: Path = ROOT) -> dict[str, Path]:
    """Every module under jgsmc/ and tuning/, by dotted name."""
    return {
        module_name(p, root): p
        for pkg in PACKAGES
        for p in sorted((root / pkg).rglob("*.py"))
        if "__pycache__" not in p.parts
    }


def imported_names(tree: ast.AST, name: str, is_package: bool) -> list[tuple[str, list[str]]]:
    """(module, names) for every import statement anywhere in ``tree`` (relative imports
    resolved against ``name``, the importing module)."""
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found.extend((a.name, []) for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                pkg = name if is_package else name.rpartition(".")[0]
                for _ in range(node.level - 1):
                    pkg = pkg.rpartition(".")[0]
                base = f"{pkg}.{base}" if base else pkg
            found.append((base, [a.name for a in node.names]))
    return found


def edges(tree: ast.AST, name: str, is_package: bool, known: set[str]) -> set[str]:
    """The modules of ``known`` that ``tree`` imports: ``from a.b import c`` is a.b.c
    where that is a module, else a.b. A package's ``__init__`` is not counted for each of
    its submodules (Python runs it first, as their container, not as a dependency)."""
    out = set()
    for module, names in imported_names(tree, name, is_package):
        targets = [f"{module}.{n}" for n in names if f"{module}.{n}" in known]
        if len(targets) < len(names) or not names:
            targets.append(module)
        out.update(t for t in targets if t in known and t != name)
    return out


def import_graph(root: Path = ROOT) -> dict[str, set[str]]:
    mods = modules(root)
    known = set(mods)
    return {
        name: edges(ast.parse(p.read_text(), str(p)), name, p.name == "__init__.py", known)
        for name, p in mods.items()
    }


def find_cycle(graph: dict[str, set[str]]) -> list[str]:
    """One import cycle as [a, b, ..., a], or [] if there is none (depth-first search)."""
    state: dict[str, int] = {}  # 1: on the current path, 2: done
    path: list[str] = []

    def visit(v: str) -> list[str]:
        state[v] = 1
        path.append(v)
        for w in sorted(graph.get(v, ())):
            if state.get(w) == 1:
                return path[path.index(w) :] + [w]
            if w not in state and (cycle := visit(w)):
                return cycle
        state[v] = 2
        path.pop()
        return []

    for v in sorted(graph):
        if v not in state and (cycle := visit(v)):
            return cycle
    return []


def test_no_import_cycle_under_jgsmc_and_tuning():
    graph = import_graph()
    assert "jgsmc.plants.spatial" in graph["jgsmc.plants.chain"]  # the graph sees imports
    assert "jgsmc.config.load" in graph["jgsmc.config.build"]  # and the config package's
    cycle = find_cycle(graph)
    assert cycle == [], "import cycle: " + " -> ".join(cycle)


def test_the_cycle_check_counts_lazy_and_type_only_imports(tmp_path):
    (tmp_path / "jgsmc" / "plants").mkdir(parents=True)
    (tmp_path / "tuning").mkdir()
    files = {
        "jgsmc/__init__.py": "",
        "jgsmc/plants/__init__.py": "from jgsmc.plants import a\n",
        "jgsmc/plants/a.py": "from typing import TYPE_CHECKING\n"
        "if TYPE_CHECKING:\n    from jgsmc.plants.b import B\n",
        "jgsmc/plants/b.py": "def f():\n    from . import c\n",
        "jgsmc/plants/c.py": "import jgsmc.plants.a as a\n",
        "tuning/__init__.py": "from jgsmc.plants import a, nothing\n",
    }
    for rel, text in files.items():
        (tmp_path / rel).write_text(text)
    graph = import_graph(tmp_path)
    assert graph["jgsmc.plants"] == {"jgsmc.plants.a"}
    assert graph["tuning"] == {"jgsmc.plants", "jgsmc.plants.a"}
    assert find_cycle(graph) == ["jgsmc.plants.a", "jgsmc.plants.b", "jgsmc.plants.c"] + [
        "jgsmc.plants.a"
    ]
    graph["jgsmc.plants.c"] = set()
    assert find_cycle(graph) == []


# --- layers ----------------------------------------------------------------------------
#
# Bottom to top: the kernel (jgsmc/ minus jgsmc/app/ and jgsmc/config/, and tuning/), the
# config package (jgsmc/config/: TOML read, checked and built into library objects), the
# application (jgsmc/app/: command line, run folders, reports, plots). A layer imports
# only those below it; benchmarks/ import the kernel and the config package, never the app.

APP, CONFIG = "jgsmc.app", "jgsmc.config"


def layer_of(path: Path) -> str:
    """'app', 'config', 'kernel' (jgsmc/ and tuning/), or '' (jgsmc/__main__.py, the
    command's entry)."""
    rel = path.relative_to(ROOT)
    if rel.parts[0] == "tuning":
        return "kernel"
    if rel.name == "__main__.py" and len(rel.parts) == 2:
        return ""
    return {"app": "app", "config": "config"}.get(rel.parts[1], "kernel")


def is_kernel(path: Path) -> bool:
    """jgsmc/ minus jgsmc/app/, jgsmc/config/ and the command's entry jgsmc/__main__.py,
    and tuning/."""
    return layer_of(path) == "kernel"


def package_imports(path: Path, package: str) -> list[str]:
    """'line: module' for each import of ``package`` (or of a name from it) in ``path``."""
    head, _, last = package.rpartition(".")
    hits = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and not node.level:
            names = [node.module or ""]
            if node.module == head:
                names += [f"{head}.{a.name}" for a in node.names if a.name == last]
        else:
            continue
        hits += [
            f"{node.lineno}: {n}" for n in names if n == package or n.startswith(package + ".")
        ]
    return hits


def app_imports(path: Path) -> list[str]:
    """'line: module' for each import of jgsmc.app (or of a name from it) in ``path``."""
    return package_imports(path, APP)


def benchmark_files() -> list[Path]:
    return sorted(ROOT.glob("benchmarks/*.py"))


def test_no_app_import_from_the_kernel_the_config_package_or_benchmarks():
    files = [p for p in modules().values() if layer_of(p) in ("kernel", "config")]
    files += benchmark_files()
    assert ROOT / "tuning" / "loss.py" in files and ROOT / "benchmarks" / "gradient.py" in files
    assert ROOT / "jgsmc" / "config" / "load.py" in files
    hits = [f"{p.relative_to(ROOT)} {h}" for p in files for h in app_imports(p)]
    assert not hits, "these import the application (jgsmc.app): " + "; ".join(hits)


def test_no_config_import_from_the_kernel():
    files = [p for p in modules().values() if is_kernel(p)]
    assert ROOT / "tuning" / "problem.py" in files and ROOT / "jgsmc" / "sim.py" in files
    hits = [f"{p.relative_to(ROOT)} {h}" for p in files for h in package_imports(p, CONFIG)]
    assert not hits, "the kernel imports the config package (jgsmc.config): " + "; ".join(hits)


def test_the_benchmarks_load_configs_through_the_config_package():
    users = [p.name for p in benchmark_files() if package_imports(p, CONFIG)]
    assert "gradient.py" in users and "tuning_study.py" in users, users


def test_the_app_import_check_sees_each_form(tmp_path):
    f = tmp_path / "x.py"
    f.write_text(
        "import jgsmc.app.cli as C\nfrom jgsmc import app, rollout\n"
        "def g():\n    from jgsmc.app.tuning import solve\n"
        "from jgsmc.apps import x\nfrom .app import y\n"
        "from jgsmc import config\nimport jgsmc.config.load\n"
    )
    assert app_imports(f) == ["1: jgsmc.app.cli", "2: jgsmc.app", "4: jgsmc.app.tuning"]
    assert package_imports(f, CONFIG) == ["7: jgsmc.config", "8: jgsmc.config.load"]


# --- sizes -----------------------------------------------------------------------------


def too_long(path: Path) -> str:
    """'<file>: <n> lines' if ``path`` is over MAX_LINES and its first line does not say
    why (LONG_MARK and a reason), else ''."""
    lines = path.read_text().splitlines()
    first = lines[0] if lines else ""
    reason = first[len(LONG_MARK) :].strip() if first.startswith(LONG_MARK) else ""
    if len(lines) <= MAX_LINES or len(reason) >= 20:
        return ""
    return f"{path.relative_to(ROOT)}: {len(lines)} lines"


def test_no_module_over_500_lines_without_saying_why():
    long = [msg for p in modules().values() if (msg := too_long(p))]
    assert not long, (
        f"over {MAX_LINES} lines: {'; '.join(long)}. Split each by job, or say why it must be"
        f" longer in a first line '{LONG_MARK}<why>'"
    )


# --- docs/architecture.md's layout tables ----------------------------------------------

CODE = re.compile(r"`([^`]+)`")


def documented_modules(text: str) -> set[str]:
    """The files named by the tables of the '## Layout' section. A table under a heading
    naming a folder (`jgsmc/app/`) is relative to it; a row whose first cell is a folder
    (`jgsmc/plants/`) names its files (`chain.py`) in the other cells."""
    section = text.split("\n## Layout", 1)[1].split("\n## ", 1)[0]
    found, base = set(), ""
    for line in section.splitlines():
        if line.startswith("###"):
            base = next((c for c in CODE.findall(line) if c.endswith("/")), "")
        if not line.startswith("| `"):
            continue
        first, *rest = line.strip("|").split("|")
        heads = CODE.findall(first)
        if len(heads) == 1 and heads[0].endswith("/"):
            folder = base + heads[0]
            found |= {folder + c for c in CODE.findall("|".join(rest)) if c.endswith(".py")}
        else:
            found |= {base + c for c in heads if c.endswith(".py")}
    return {os.path.normpath(f) for f in found}


def test_architecture_lists_every_module():
    named = documented_modules((ROOT / "docs" / "architecture.md").read_text())
    files = {str(p.relative_to(ROOT)) for p in modules().values()}
    assert not files - named, f"docs/architecture.md's layout tables omit {sorted(files - named)}"
    assert not named - files, f"docs/architecture.md's layout tables name {sorted(named - files)}"


def test_the_layout_reader_reads_folders_and_rows():
    text = (
        "# A\n## Layout\n### Kernel\n| module | purpose |\n|---|---|\n"
        "| `jgsmc/sim.py` | x |\n| `jgsmc/plants/` | `chain.py` (`ChainPlant`), `dh.py` |\n"
        "### Application (`jgsmc/app/`)\n| `cli.py`, `../main.py` | the `a.py` commands |\n"
        "## Interfaces\n| `jgsmc/other.py` | after the section |\n"
    )
    assert documented_modules(text) == {
        "jgsmc/sim.py",
        "jgsmc/plants/chain.py",
        "jgsmc/plants/dh.py",
        "jgsmc/app/cli.py",
        "jgsmc/main.py",
    }
