"""The direction of imports inside ``src/volt3d`` (docs/architecture.md), read statically with ``ast``.

Arrows point down: ``cli → engine | evaluation | demo | paper → models | data | metrics``, with the generic
``config`` (and ``domains``, ``fileio``) at the bottom. Every import counts: ``import a.b``,
``from a import b`` (``b`` may be a submodule), relative imports, imports inside functions, and
``importlib.import_module("...")`` with a literal name. A failure lists each offending ``file:line`` and
what it imports.
"""

from __future__ import annotations

import ast
from pathlib import Path
from typing import NamedTuple

import pytest

SRC = Path(__file__).resolve().parents[1] / "src"
PACKAGE = SRC / "volt3d"


class Import(NamedTuple):
    module: str  # the importing module, e.g. volt3d.models.volt
    path: Path
    line: int
    target: str  # a module the statement may import, absolute, e.g. volt3d.config
    statement: str  # the statement as written, e.g. "from volt3d.config import apply_overrides"

    def where(self) -> str:
        path = self.path.relative_to(SRC.parent) if self.path.is_absolute() else self.path
        return f"{path}:{self.line}: {self.statement}"


def module_name(path: Path) -> str:
    """``src/volt3d/models/volt.py`` -> ``volt3d.models.volt``; a package's ``__init__.py`` -> the package."""
    parts = list(path.relative_to(SRC).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def imports_of(source: str, module: str, is_package: bool, path: Path = Path("<string>")) -> list[Import]:
    """The modules each import statement of ``source`` (module ``module``) may import, absolute.

    ``from a import b`` gives both ``a`` and ``a.b``, since ``b`` may be a submodule; a relative import is
    resolved against the package of ``module`` (the module itself when ``is_package``)."""
    package = module if is_package else module.rpartition(".")[0]
    found: list[Import] = []
    for node in ast.walk(ast.parse(source, str(path))):
        targets: list[str] = []
        if isinstance(node, ast.Import):
            targets = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                parent = package.split(".")[: len(package.split(".")) - (node.level - 1)]
                base = ".".join([*parent, *([node.module] if node.module else [])])
            targets = [base] + [f"{base}.{alias.name}" for alias in node.names if alias.name != "*"]
        elif isinstance(node, ast.Call) and _is_import_module(node.func) and node.args \
                and isinstance(node.args[0], ast.Constant) and isinstance(node.args[0].value, str):
            targets = [node.args[0].value]
        found += [Import(module, path, node.lineno, t, ast.unparse(node)) for t in targets if t]
    return found


def _is_import_module(func: ast.expr) -> bool:
    return (isinstance(func, ast.Attribute) and func.attr == "import_module") or \
        (isinstance(func, ast.Name) and func.id == "import_module")


def within(name: str, prefix: str) -> bool:
    return name == prefix or name.startswith(prefix + ".")


def all_imports() -> list[Import]:
    out: list[Import] = []
    for path in sorted(PACKAGE.rglob("*.py")):
        out += imports_of(path.read_text(), module_name(path), path.name == "__init__.py", path)
    return out


class Rule(NamedTuple):
    name: str
    applies: object  # (importing module) -> bool
    forbidden: tuple[str, ...]  # module prefixes; ("volt3d",) with `allowed` for "no other volt3d module"
    allowed: tuple[str, ...] = ()

    def violations(self, imports: list[Import]) -> list[Import]:
        return [i for i in imports if self.applies(i.module)
                and any(within(i.target, f) for f in self.forbidden)
                and not any(within(i.target, a) for a in self.allowed)]


BASE = ("volt3d.config", "volt3d.domains", "volt3d.fileio")
# The two halves of the diagram in docs/architecture.md: what a run, an evaluation or a reconstruction is
# made of, and what makes them.
LOWER = ("volt3d.models", "volt3d.data", "volt3d.metrics", "volt3d.losses", "volt3d.fast", "volt3d.recipe",
         "volt3d.checkpoint", "volt3d.rundir", "volt3d.distributed", "volt3d.threads", "volt3d.segment",
         "volt3d.image_sources", *BASE)
UPPER = ("volt3d.engine", "volt3d.step", "volt3d.loaders", "volt3d.prediction", "volt3d.faults",
         "volt3d.evaluation", "volt3d.analysis", "volt3d.plots", "volt3d.report", "volt3d.inference",
         "volt3d.images", "volt3d.masking", "volt3d.photos", "volt3d.segment_train", "volt3d.app",
         "volt3d.app_backend", "volt3d.app_masks", "volt3d.app_ui", "volt3d.demo", "volt3d.paper",
         "volt3d.cli")
RULES = [
    Rule("models import no training, data, evaluation, paper or cli code",
         lambda m: within(m, "volt3d.models"),
         ("volt3d.data", "volt3d.engine", "volt3d.recipe", "volt3d.training", "volt3d.cli",
          "volt3d.evaluation", "volt3d.paper")),
    Rule("data imports no models, training, evaluation or cli code",
         lambda m: within(m, "volt3d.data"),
         ("volt3d.models", "volt3d.engine", "volt3d.recipe", "volt3d.cli", "volt3d.evaluation")),
    Rule("metrics imports no other volt3d module",
         lambda m: m == "volt3d.metrics", ("volt3d",), allowed=("volt3d.metrics",)),
    Rule("the generic base (config, domains, fileio) imports no other volt3d module",
         lambda m: m in BASE, ("volt3d",), allowed=BASE),
    Rule("the lower layers (models, data, metrics, recipe, checkpoint, ...) import no upper one",
         lambda m: any(within(m, low) for low in LOWER), UPPER),
    Rule("only volt3d.cli (and volt3d/__main__.py) imports volt3d.cli",
         lambda m: not within(m, "volt3d.cli") and m != "volt3d.__main__", ("volt3d.cli",)),
]


@pytest.fixture(scope="module")
def imports() -> list[Import]:
    return all_imports()


@pytest.mark.parametrize("rule", RULES, ids=[r.name for r in RULES])
def test_import_direction(rule, imports):
    bad = sorted({i.where() for i in rule.violations(imports)})
    assert not bad, f"{rule.name}: {len(bad)} import(s) point the wrong way:\n" + "\n".join(bad)


def test_every_layer_is_read(imports):
    """The rules above are not vacuous: each layer they name has modules, and their imports are seen."""
    modules = {i.module for i in imports}
    for layer in ("volt3d.models", "volt3d.data", "volt3d.cli"):
        assert any(within(m, layer) for m in modules), f"no module of {layer} found under {PACKAGE}"
    assert (PACKAGE / "metrics.py").is_file()
    assert any(i.module == "volt3d.models.volt" and i.target == "volt3d.models.registry" for i in imports)


def test_the_reader_sees_every_kind_of_import():
    source = (
        "import volt3d.engine as e, os\n"
        "from volt3d import cli\n"
        "from . import registry\n"
        "from ..data.binvox import read_binvox\n"
        "def f():\n"
        "    from volt3d.recipe import TrainConfig\n"
        "    return importlib.import_module('volt3d.paper.plan')\n"
    )
    got = {(i.line, i.target) for i in imports_of(source, "volt3d.models.volt", is_package=False)}
    assert {(1, "volt3d.engine"), (1, "os"), (2, "volt3d.cli"), (3, "volt3d.models.registry"),
            (4, "volt3d.data.binvox"), (6, "volt3d.recipe"), (7, "volt3d.paper.plan")} <= got
    relative = {i.target for i in imports_of("from . import x\nfrom .y import z\n", "volt3d.data",
                                             is_package=True)}
    assert {"volt3d.data.x", "volt3d.data.y", "volt3d.data.y.z"} <= relative
