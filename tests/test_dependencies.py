"""What the code imports is what pyproject.toml declares, and the other way round.

Every third-party top-level module imported (an ast walk, so nothing is
executed) by jgsmc/ and tuning/ is mapped to its distribution
(``importlib.metadata.packages_distributions``) and must be declared:

- imported at module level: in [project] dependencies;
- imported only lazily (inside a function body, under ``if TYPE_CHECKING:``, or
  in a ``try:`` that catches ImportError): in [project] dependencies or in an
  optional extra other than the test and docs ones (cma, numba, scipy, ...).

benchmarks/ may also use the bench extra; tests/ may use the test extra. And every
declared dependency is used: [project] dependencies by the package, the bench
extra by benchmarks/ or lazily by the package, the test extra by tests/, by the
package, or as a command that .ci/run runs.
"""

import ast
import importlib.metadata
import re
import sys
import tomllib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PYPROJECT = tomllib.loads((ROOT / "pyproject.toml").read_text())
FIRST_PARTY = {"jgsmc", "tuning", "peers", "helpers", "conftest", "benchmarks"}
# Distributions whose installed files do not name their top-level module, so that
# packages_distributions() cannot map it (pin installs pinocchio through cmeel).
KNOWN = {"pinocchio": "pin"}
TOOLS = {"pytest", "ruff"}  # test-extra entries used as commands, not imports
# test-extra pytest plugins, and the option that tests/conftest.py sets to use each
# (--all's worker processes)
PLUGINS = {"pytest-xdist": "config.option.numprocesses"}


def normalize(name: str) -> str:
    return re.sub(r"[-_.]+", "-", name).lower()


def requirement_name(req: str) -> str:
    return normalize(re.match(r"\s*([A-Za-z0-9][A-Za-z0-9._-]*)", req).group(1))


DEPENDENCIES = {requirement_name(r) for r in PYPROJECT["project"]["dependencies"]}
EXTRAS = {
    extra: {requirement_name(r) for r in reqs}
    for extra, reqs in PYPROJECT["project"].get("optional-dependencies", {}).items()
}
RUNTIME_EXTRAS = set().union(*(v for k, v in EXTRAS.items() if k not in ("test", "docs")))


def imports(path: Path) -> list[tuple[str, int, bool]]:
    """(top-level module, line, lazy) for each absolute import in the file."""
    found = []

    def visit(node, lazy):
        for child in ast.iter_child_nodes(node):
            inner = lazy
            if isinstance(child, ast.FunctionDef | ast.AsyncFunctionDef | ast.Lambda):
                inner = True
            elif isinstance(child, ast.If) and "TYPE_CHECKING" in ast.unparse(child.test):
                inner = True
            elif isinstance(child, ast.Try) and any(
                h.type is not None and "ImportError" in ast.unparse(h.type) for h in child.handlers
            ):
                inner = True
            if isinstance(child, ast.Import):
                found.extend((a.name.split(".")[0], child.lineno, lazy) for a in child.names)
            elif isinstance(child, ast.ImportFrom) and child.level == 0 and child.module:
                found.append((child.module.split(".")[0], child.lineno, lazy))
            visit(child, inner)

    visit(ast.parse(path.read_text(), str(path)), False)
    return found


MAPPING = importlib.metadata.packages_distributions()


def distributions(module: str) -> set[str]:
    """The distributions providing ``module``: installed ones, else KNOWN, else its name."""
    names = MAPPING.get(module) or [KNOWN.get(module, module)]
    return {normalize(n) for n in names}


def third_party(paths) -> list[tuple[str, Path, int, bool]]:
    out = []
    for path in paths:
        for module, line, lazy in imports(path):
            if module not in sys.stdlib_module_names and module not in FIRST_PARTY:
                out.append((module, path, line, lazy))
    return out


def sources(*folders: str) -> list[Path]:
    return sorted(p for f in folders for p in (ROOT / f).rglob("*.py"))


PACKAGE = third_party(sources("jgsmc", "tuning"))


def where(path: Path, line: int) -> str:
    return f"{path.relative_to(ROOT)}:{line}"


def test_the_walk_sees_the_packages_imports():
    modules = {m for m, *_ in PACKAGE}
    assert {"jax", "numpy", "optax", "matplotlib"} <= modules
    assert ("cma", True) in {(m, lazy) for m, _, _, lazy in PACKAGE}  # tuning.baselines


def test_package_imports_are_declared():
    bad = []
    for module, path, line, lazy in PACKAGE:
        dists = distributions(module)
        allowed = DEPENDENCIES | (RUNTIME_EXTRAS if lazy else set())
        if not dists & allowed:
            kind = "lazily imported, not in [project] dependencies or a runtime extra"
            if not lazy:
                kind = "imported at module level, not in [project] dependencies"
                if dists & RUNTIME_EXTRAS:
                    kind += " (it is in an extra: import it inside the function that needs it)"
            bad.append(f"{module} ({', '.join(sorted(dists))}) at {where(path, line)}: {kind}")
    assert not bad, "\n".join(bad)


def test_every_dependency_is_imported_by_the_package():
    used = set().union(*(distributions(m) for m, *_ in PACKAGE))
    assert not DEPENDENCIES - used, f"declared but never imported: {DEPENDENCIES - used}"


def test_benchmark_imports_are_declared_and_the_bench_extra_used():
    bench = third_party(sources("benchmarks"))
    allowed = DEPENDENCIES | EXTRAS.get("bench", set())
    bad = [f"{m} at {where(p, line)}" for m, p, line, _ in bench if not distributions(m) & allowed]
    assert not bad, "benchmarks import what neither dependencies nor the bench extra declare: " + (
        "; ".join(bad)
    )
    used = set().union(*(distributions(m) for m, *_ in bench + PACKAGE))
    unused = EXTRAS.get("bench", set()) - used
    assert not unused, f"the bench extra declares what nothing imports: {unused}"


def test_test_imports_are_declared_and_the_test_extra_used():
    tests = third_party(sources("tests"))
    allowed = DEPENDENCIES | EXTRAS["test"]
    bad = [f"{m} at {where(p, line)}" for m, p, line, _ in tests if not distributions(m) & allowed]
    assert not bad, "tests import what neither dependencies nor the test extra declare: " + (
        "; ".join(bad)
    )
    ci = (ROOT / ".ci" / "run").read_text()
    assert all(re.search(rf"\b{tool}\b", ci) for tool in TOOLS)
    conftest = (ROOT / "tests" / "conftest.py").read_text()
    assert all(option in conftest for option in PLUGINS.values())
    assert set(PLUGINS) <= EXTRAS["test"], "a pytest plugin addopts uses is not in the test extra"
    used = set().union(*(distributions(m) for m, *_ in tests + PACKAGE)) | TOOLS | set(PLUGINS)
    unused = EXTRAS["test"] - used
    assert not unused, f"the test extra declares what no test imports: {unused}"


@pytest.mark.parametrize("extra", ["test", "bench", "docs"])
def test_the_extras_exist(extra):
    assert EXTRAS.get(extra), f"pyproject.toml has no [project.optional-dependencies] {extra}"
