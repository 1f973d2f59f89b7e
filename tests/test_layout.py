"""The import rules of the layout (docs/development.md: "Layout", the import rules), read from the source with ``ast``.

Every import counts, including the lazy ones inside functions.  Run ``pytest tests/test_layout.py`` to see
every broken rule, import cycle and private import with its file and line.
"""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("cosim", "fmus", "optim", "reports")  # the repository's folders that are smcilc's subpackages
BOTTOM = ("smcilc.cosim.io", "smcilc.cosim.version")  # dependency-free: every layer may use them
TOP = ("smcilc.cosim.cli", "smcilc.cosim.api")  # compose the master with verification and reports

# (packages the rule applies to, modules exempt from it, forbidden import prefixes, why)
RULES = (
    (("smcilc.cosim.ilc",), (), ("fmpy", "smcilc.cosim.fmi"),
     "the ILC algorithms work on arrays and the plant protocol"),
    (("smcilc.cosim",), ("smcilc.cosim.fmi",), ("fmpy",), "smcilc.cosim.fmi is the only fmpy-aware code of the master"),
    (("smcilc.cosim.fmi",), (), ("smcilc.cosim.campaign", "smcilc.cosim.isolation", "smcilc.cosim.checkpoint",
                                 "smcilc.cosim.result_set", "smcilc.cosim.regress", "smcilc.cosim.paper"),
     "the FMU adapter sits below the campaign and knows nothing of it"),
    (("smcilc.cosim",), TOP, ("matplotlib", "casadi", "smcilc.reports"),
     "the master never plots; only the CLI and the API compose it with reports"),
    (("smcilc.cosim",), (*TOP, "smcilc.cosim.regress.case"), ("smcilc.optim",),
     "the master never verifies; the CLI, the API and a regression case compose a campaign with its verification"),
    (("smcilc",), ("smcilc.cosim.regress.engine",), ("dask", "distributed"),
     "only the regression engine talks to Dask"),
    (("smcilc.optim",), (), ("fmpy", "matplotlib", "smcilc.reports", "smcilc.fmus"), "optim works on plain arrays"),
    (("smcilc.reports",), (), ("fmpy", "smcilc.cosim.fmi", "casadi", "smcilc.fmus"),
     "reports only read results and certificates"),
)
# optim may use the bottom layer of cosim only
ONLY_BOTTOM = ((("smcilc.optim",), "smcilc.cosim", "optim uses only cosim's bottom layer (io, version)"),)


def module_name(path: Path, root: Path) -> str:
    parts = path.relative_to(root).with_suffix("").parts
    return ".".join(("smcilc", *(parts[:-1] if parts[-1] == "__init__" else parts)))


def package_modules(root: Path) -> dict[str, Path]:
    """Every module of the smcilc package under ``root`` (its four folders and the root ``__init__.py``)."""
    found = {"smcilc": root / "__init__.py"} if (root / "__init__.py").is_file() else {}
    for package in PACKAGES:
        for path in sorted((root / package).glob("**/*.py")):
            found[module_name(path, root)] = path
    return found


def imports(path: Path, module: str) -> list[tuple[int, str, list[str]]]:
    """``(line, module, names)`` of every import in a file, relative ones made absolute."""
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    found = []
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"), filename=str(path))):
        if isinstance(node, ast.Import):
            found += [(node.lineno, alias.name, []) for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                parts = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join([*parts, *([base] if base else [])])
            found.append((node.lineno, base, [alias.name for alias in node.names]))
    return found


def _within(name: str, prefixes: tuple[str, ...]) -> bool:
    return any(name == p or name.startswith(p + ".") for p in prefixes)


def import_graph(root: Path) -> tuple[dict[str, set[str]], list[str]]:
    """Edges module -> package module it imports, and the lines that import another module's private names."""
    modules = package_modules(root)
    edges: dict[str, set[str]] = {m: set() for m in modules}
    private = []
    for module, path in modules.items():
        for line, name, names in imports(path, module):
            targets = [name] + [f"{name}.{n}" for n in names]
            edges[module] |= {t for t in targets if t in modules and t != module}
            if name in modules and name != module:
                for n in names:
                    if n.startswith("_") and not n.startswith("__") and f"{name}.{n}" not in modules:
                        private.append(f"{path.relative_to(root)}:{line}: {module} imports {n} from {name}")
    return edges, private


def cycles(edges: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan), each sorted."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(edges[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                found.append(sorted(component))

    for v in sorted(edges):
        if v not in index:
            visit(v)
    return sorted(found)


def violations(root: Path) -> list[str]:
    """Lines of the form ``file:line: module imports X (rule)`` for every broken rule under ``root``."""
    out = []
    for module, path in package_modules(root).items():
        for line, name, names in imports(path, module):
            targets = [name, *(f"{name}.{n}" for n in names)]
            for packages, exempt, forbidden, why in RULES:
                if not _within(module, packages) or _within(module, exempt):
                    continue
                out += [f"{path.relative_to(root)}:{line}: {module} imports {t} ({why})"
                        for t in targets if _within(t, forbidden)]
            for packages, below, why in ONLY_BOTTOM:
                if not _within(module, packages) or not _within(name, (below,)) or _within(name, BOTTOM):
                    continue
                out += [f"{path.relative_to(root)}:{line}: {module} imports {t} ({why})"
                        for t in ([f"{name}.{n}" for n in names] or [name]) if not _within(t, BOTTOM)]
    edges, private = import_graph(root)
    out += [f"import cycle: {' <-> '.join(c)}" for c in cycles(edges)]
    out += [f"{p} (another module's private name)" for p in private]
    return sorted(set(out))


def test_layout_import_rules_hold():
    assert violations(ROOT) == []


def test_layout_has_the_designed_packages():
    for package in ("cosim/fmi", "cosim/ilc", "cosim/paper", "cosim/regress", "optim", "reports", "fmus"):
        assert (ROOT / package / "__init__.py").is_file(), package
    assert (ROOT / "__init__.py").is_file()  # the smcilc package itself: its public API
    assert (ROOT / "cosim" / "io.py").is_file()


def _tree(tmp_path: Path, files: dict[str, str]) -> Path:
    for rel, text in files.items():
        (tmp_path / rel).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / rel).write_text(text)
    for package in PACKAGES:
        (tmp_path / package).mkdir(exist_ok=True)
    return tmp_path


def test_import_rule_checker_finds_each_kind_of_violation(tmp_path):
    bad = {
        "cosim/ilc/laws.py": "import fmpy\n",
        "cosim/ilc/identify.py": "def f():\n    from smcilc.cosim.fmi.plant import FmuPlant\n",
        "cosim/campaign.py": "def g():\n    import matplotlib.pyplot as plt\n",
        "cosim/scenario.py": "from fmpy.fmi2 import FMU2Slave\n",
        "optim/problem.py": "from smcilc.cosim import campaign\n",
        "optim/data.py": "from smcilc.fmus.atomic import write_text_atomic\n",
        "reports/results.py": "from smcilc.cosim.fmi import plant\n",
        "reports/html.py": "from smcilc.fmus.build import sha256_file\n",
        "cosim/regress/run.py": "def h():\n    from smcilc.reports import regress_html\n",
        "cosim/regress/suite.py": "from smcilc.optim import verify\n",
        "cosim/regress/compare.py": "import distributed\n",
        "cosim/fmi/worker.py": "def s():\n    from smcilc.cosim.isolation import serve_job\n",
        "cosim/fmi/plant.py": "from ..campaign import CampaignResult\n",  # relative imports count too
    }
    good = {"cosim/fmi/instance.py": "import fmpy\n", "cosim/cli.py": "from smcilc.optim import verify\n",
            "cosim/api.py": "from smcilc.reports.results import load_campaign\n",
            "reports/figures.py": "from smcilc.cosim.scenario import Scenario\n",
            "optim/certificate.py": "from smcilc.cosim.io import write_json\nfrom smcilc.cosim import version\n",
            "cosim/regress/case.py": "def v():\n    from smcilc.optim import verify\n",
            "cosim/regress/engine.py": "from distributed import LocalCluster\n"}
    found = violations(_tree(tmp_path, {**bad, **good}))
    assert sorted({line.split(":")[0] for line in found}) == sorted(bad)


def test_cycle_and_private_checks_find_what_they_look_for(tmp_path):
    files = {
        "__init__.py": "",
        "cosim/a.py": "from smcilc.cosim.b import x\n",
        "cosim/b.py": "def f():\n    from smcilc.cosim import a\n",  # lazy imports close cycles too
        "cosim/c.py": "from .d import y\n",
        "cosim/d.py": "from smcilc.cosim.e import z\n",
        "cosim/e.py": "from smcilc.cosim.c import w\n",
        "cosim/f.py": "from smcilc.cosim.a import _hidden\n",
        "cosim/g.py": "from smcilc.cosim.a import public\nfrom smcilc.cosim import a\n",  # no cycle, no private
        "optim/__init__.py": "from smcilc.optim.h import k\n",
        "optim/h.py": "from smcilc.optim import k2\n",  # a module importing its own package's __init__
    }
    found = violations(_tree(tmp_path, files))
    assert "import cycle: smcilc.cosim.a <-> smcilc.cosim.b" in found
    assert "import cycle: smcilc.cosim.c <-> smcilc.cosim.d <-> smcilc.cosim.e" in found
    assert "import cycle: smcilc.optim <-> smcilc.optim.h" in found
    assert any("imports _hidden from smcilc.cosim.a" in line for line in found)
    assert len(found) == 4, found
