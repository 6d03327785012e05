"""The kernel does not depend on the application (issue 13).

The kernel is every module under jgsmc/ except jgsmc/app/**, the config package
jgsmc/config/** and jgsmc/__main__.py (the command's entry), and every module of
tuning/. Importing any of them must not import the application (jgsmc.app), the
config package (jgsmc.config) or what only those need
(matplotlib for figures, tomllib for configs, tqdm for progress bars), and their
source must not read or write files or raise the application's ConfigError:
the kernel raises ValueError (jgsmc.errors.invalid) and the app converts.
"""

import ast
import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
FORBIDDEN = ("matplotlib", "tomllib", "tomli_w", "tqdm", "jgsmc.app", "jgsmc.config")
# Calls that touch the file system: open(...), x.open(...), Path(...).write_text(...)
FILE_CALLS = ("open", "write_text", "write_bytes")


def kernel_files() -> list[Path]:
    files = sorted((ROOT / "jgsmc").rglob("*.py")) + sorted((ROOT / "tuning").rglob("*.py"))
    above = (ROOT / "jgsmc" / "app", ROOT / "jgsmc" / "config")
    return [
        f
        for f in files
        if not any(p in f.parents for p in above) and f != ROOT / "jgsmc" / "__main__.py"
    ]


def module_name(path: Path) -> str:
    parts = path.relative_to(ROOT).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


KERNEL = [module_name(f) for f in kernel_files()]

# Imports every kernel module in one fresh interpreter. A finder at the front of
# sys.meta_path sees each forbidden module the first time it is looked for and
# charges it to the innermost kernel module on the stack (module and line), so the
# report names the import to remove; sys.modules is checked at the end as well.
PROBE = """
import importlib, json, sys
forbidden, kernel = {forbidden!r}, set({modules!r})

def is_bad(name):
    return any(name == f or name.startswith(f + ".") for f in forbidden)

found = {{}}

class Watch:
    @staticmethod
    def find_spec(name, path=None, target=None):
        if is_bad(name):
            frame = sys._getframe(1)
            while frame is not None and frame.f_globals.get("__name__") not in kernel:
                frame = frame.f_back
            if frame is not None:
                where = f"{{frame.f_globals['__name__']}} line {{frame.f_lineno}}"
                found.setdefault(where, name)
        return None

sys.meta_path.insert(0, Watch)
for name in sorted(kernel):
    importlib.import_module(name)
print(json.dumps({{"found": found, "imported": sorted(m for m in sys.modules if is_bad(m))}}))
"""


def test_the_kernel_is_every_module_outside_the_app():
    assert "jgsmc.scan" in KERNEL and "tuning.loss" in KERNEL and "jgsmc" in KERNEL
    assert not any(m.startswith(("jgsmc.app", "jgsmc.config")) for m in KERNEL)
    assert "jgsmc.__main__" not in KERNEL


@pytest.mark.slow
def test_importing_the_kernel_imports_no_application_module():
    code = PROBE.format(forbidden=FORBIDDEN, modules=KERNEL)
    out = subprocess.run(
        [sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=300
    )
    assert out.returncode == 0, out.stderr[-3000:]
    probe = json.loads(out.stdout.strip().splitlines()[-1])
    imports = "; ".join(f"{where} imports {name}" for where, name in probe["found"].items())
    assert probe["found"] == {}, f"the kernel imports the application's modules: {imports}"
    assert probe["imported"] == [], f"imported by the kernel: {probe['imported']}"


def file_and_config_uses(tree: ast.AST) -> list[str]:
    """'line: what' for each open(...) / .open(...) / .write_text(...) / .write_bytes(...)
    call and each use of a name ConfigError (an import, a raise, an except)."""
    hits = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Call):
            f = node.func
            name = getattr(f, "id", None) or getattr(f, "attr", "")
            if name in FILE_CALLS:
                hits.append(f"{node.lineno}: {name}(...)")
        elif isinstance(node, ast.Name) and node.id == "ConfigError":
            hits.append(f"{node.lineno}: ConfigError")
        elif isinstance(node, ast.Attribute) and node.attr == "ConfigError":
            hits.append(f"{node.lineno}: .ConfigError")
        elif isinstance(node, ast.alias) and node.name.split(".")[-1] == "ConfigError":
            hits.append(f"{node.lineno}: import ConfigError")
    return hits


@pytest.mark.parametrize("path", kernel_files(), ids=module_name)
def test_kernel_source_writes_no_file_and_raises_no_config_error(path):
    hits = file_and_config_uses(ast.parse(path.read_text(), str(path)))
    assert not hits, f"{path.relative_to(ROOT)}: " + "; ".join(hits)


def test_the_source_check_sees_what_it_looks_for():
    src = (
        "from jgsmc.config.errors import ConfigError\n"
        "def f(p):\n"
        "    with open(p) as fh:\n"
        "        fh.read()\n"
        "    Path(p).write_text('x')\n"
        "    raise ConfigError('a', 'b', 'c')\n"
    )
    hits = file_and_config_uses(ast.parse(src))
    assert [h.split(": ", 1)[1] for h in sorted(hits, key=lambda h: int(h.split(":")[0]))] == [
        "import ConfigError",
        "open(...)",
        "write_text(...)",
        "ConfigError",
    ]
