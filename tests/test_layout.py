"""The import rules of the layout (DESIGN.md section 3), read from the source with ``ast``.

Every import counts, including the lazy ones inside functions.
"""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

# (packages the rule applies to, files exempt from it, forbidden import prefixes, why)
RULES = (
    (("cosim.ilc",), (), ("fmpy", "cosim.fmi"), "the ILC algorithms work on arrays and the plant protocol"),
    (("cosim",), ("cosim.fmi",), ("fmpy",), "cosim.fmi is the only fmpy-aware code of the master"),
    (("cosim",), ("cosim.cli",), ("matplotlib", "casadi", "reports"),
     "the master never plots; only the CLI composes it with reports"),
    (("cosim",), ("cosim.cli", "cosim.regress.case"), ("optim",),
     "the master never verifies; the CLI and a regression case compose a campaign with its verification"),
    (("cosim", "optim", "reports", "fmus"), ("cosim.regress.engine",), ("dask", "distributed"),
     "only the regression engine talks to Dask"),
    (("optim",), (), ("fmpy", "cosim", "matplotlib", "reports"), "optim works on plain arrays"),
    (("reports",), (), ("fmpy", "cosim.fmi", "casadi"), "reports only read results and certificates"),
)


def module_name(path: Path, root: Path) -> str:
    parts = path.relative_to(root).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def imported_modules(path: Path) -> list[tuple[int, str]]:
    """Every absolute module a file imports (``from a.b import c`` gives ``a.b`` and ``a.b.c``)."""
    found = []
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"), filename=str(path))):
        if isinstance(node, ast.Import):
            found += [(node.lineno, alias.name) for alias in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            found.append((node.lineno, node.module))
            found += [(node.lineno, f"{node.module}.{alias.name}") for alias in node.names]
    return found


def _within(name: str, prefixes: tuple[str, ...]) -> bool:
    return any(name == p or name.startswith(p + ".") for p in prefixes)


def violations(root: Path) -> list[str]:
    """Lines of the form ``file:line: module imports X (rule)`` for every broken rule under ``root``."""
    out = []
    for path in sorted(root.glob("*/**/*.py")):
        if ".venv" in path.parts or "tests" in path.parts:
            continue
        module = module_name(path, root)
        for packages, exempt, forbidden, why in RULES:
            if not _within(module, packages) or _within(module, exempt):
                continue
            for line, name in imported_modules(path):
                if _within(name, forbidden):
                    out.append(f"{path.relative_to(root)}:{line}: {module} imports {name} ({why})")
    return sorted(set(out))


def test_layout_import_rules_hold():
    assert violations(ROOT) == []


def test_layout_has_the_designed_packages():
    for package in ("cosim/fmi", "cosim/ilc", "cosim/paper", "cosim/regress", "optim", "reports", "fmus"):
        assert (ROOT / package / "__init__.py").is_file(), package


def test_import_rule_checker_finds_each_kind_of_violation(tmp_path):
    bad = {
        "cosim/ilc/laws.py": "import fmpy\n",
        "cosim/ilc/identify.py": "def f():\n    from cosim.fmi.plant import FmuPlant\n",
        "cosim/campaign.py": "def g():\n    import matplotlib.pyplot as plt\n",
        "cosim/scenario.py": "from fmpy.fmi2 import FMU2Slave\n",
        "optim/problem.py": "from cosim import campaign\n",
        "reports/results.py": "from cosim.fmi import plant\n",
        "cosim/regress/run.py": "def h():\n    from reports import regress_html\n",
        "cosim/regress/suite.py": "from optim import verify\n",
        "cosim/regress/compare.py": "import distributed\n",
    }
    good = {"cosim/fmi/plant.py": "import fmpy\n", "cosim/cli.py": "from optim import verify\n",
            "reports/figures.py": "from cosim.scenario import Scenario\n",
            "cosim/regress/case.py": "def v():\n    from optim import verify\n",
            "cosim/regress/engine.py": "from distributed import LocalCluster\n"}
    for rel, text in {**bad, **good}.items():
        (tmp_path / rel).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / rel).write_text(text)
    found = violations(tmp_path)
    assert sorted({line.split(":")[0] for line in found}) == sorted(bad)
