"""core/ and drivers/ load without textual; --batch never imports it; the headless program in
dozer_tui never reaches the Textual app (dozer_tui.tui); no import circles; the bare package names
resolve to this project's folders."""

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
HEADLESS = ["core.config", "core.vehicle", "core.trajectory", "core.kalman", "core.controllers",
            "core.plant", "core.runner", "core.session", "core.analysis", "core.calibration",
            "core.calibration.circlefit", "drivers.simulated", "drivers.geocom",
            "drivers.geocom_emulator", "drivers.interface_box", "drivers.interface_box_emulator",
            "drivers.serial_lines", "drivers.prism_paths", "drivers.sps930",
            "dozer_tui.cli", "dozer_tui.options", "dozer_tui.assembly", "dozer_tui.instruments",
            "dozer_tui.services", "dozer_tui.latency",
            "dozer_tui.commands.batch", "dozer_tui.commands.calibration", "dozer_tui.commands.bench",
            "dozer_tui.commands.sessions", "dozer_tui.commands.trajectory",
            "dozer_tui.commands.instrument", "dozer_tui.commands.sweep", "dozer_tui.commands.tune",
            "dozer_tui.experiments.run", "dozer_tui.experiments.sweep", "dozer_tui.experiments.tune",
            "dozer_tui.experiments.aggregate", "dozer_tui.benchmarks.sections"]


@pytest.mark.parametrize("module", HEADLESS)
def test_headless_module_does_not_import_textual(module):
    code = (f"import sys, importlib; importlib.import_module({module!r}); "
            "bad = [m for m in ('textual', 'rich', 'textual_plotext') if m in sys.modules]; "
            "print(','.join(bad))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd="/")
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == ""


def test_core_does_not_import_drivers_or_tui():
    code = ("import sys, core.runner, core.calibration.drives, core.session; "
            "print([m for m in sys.modules if m.startswith(('drivers', 'dozer_tui'))])")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd="/")
    assert out.stdout.strip() == "[]"


def test_batch_run_never_loads_textual(tmp_path):
    code = ("import sys; from dozer_tui.cli import main; "
            f"rc = main(['--batch', '--laps', '1', '--sessions-dir', {str(tmp_path)!r}]); "
            "print('TEXTUAL' if 'textual' in sys.modules else 'clean', rc)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd="/")
    assert out.stdout.strip().splitlines()[-1] == "clean 0", out.stderr


def test_package_names_resolve_to_this_project():
    import core
    import dozer_tui
    import drivers

    for pkg in (core, drivers, dozer_tui):
        assert Path(pkg.__file__).resolve().parent.parent == ROOT


def _module_imports(root: Path, type_checking: bool = True) -> dict[str, set[str]]:
    """Each project module -> the project modules it imports, at any depth of its code: a
    function-level import counts, and so does one under `if TYPE_CHECKING:` (it never runs, but
    it is an arrow in the picture a reader draws); type_checking=False leaves those out."""
    import ast

    modules: dict[str, Path] = {}
    for pkg in ("core", "drivers", "dozer_tui"):
        for path in sorted((root / pkg).rglob("*.py")):
            parts = list(path.relative_to(root).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts.pop()
            modules[".".join(parts)] = path

    def resolve(name: str) -> str | None:
        while name and name not in modules:
            name = name.rpartition(".")[0]
        return name or None

    def type_checking_only(node, parents) -> bool:
        return any(isinstance(p, ast.If) and "TYPE_CHECKING" in ast.unparse(p.test) for p in parents)

    graph: dict[str, set[str]] = {}
    for name, path in modules.items():
        is_pkg = path.name == "__init__.py"
        tree = ast.parse(path.read_text(), filename=str(path))
        targets: set[str] = set()
        stack = [(tree, [])]
        while stack:
            node, parents = stack.pop()
            for child in ast.iter_child_nodes(node):
                stack.append((child, parents + [node]))
            if not type_checking and type_checking_only(node, parents):
                continue
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                if node.level:
                    base = name.split(".") if is_pkg else name.split(".")[:-1]
                    base = base[: len(base) - (node.level - 1)]
                    mod = ".".join(base + ([node.module] if node.module else []))
                else:
                    mod = node.module or ""
                names = [f"{mod}.{a.name}" for a in node.names] + [mod]
            else:
                continue
            for n in names:
                target = resolve(n)
                if target and target != name:
                    targets.add(target)
        graph[name] = targets
    return graph


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components of more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph.get(v, ())):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                found.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return found


def test_cycle_finder_sees_a_cycle():
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert _cycles({"a": {"b"}, "b": set()}) == []


def test_cycle_check_counts_type_checking_imports(tmp_path):
    pkg = tmp_path / "core"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("")
    (pkg / "a.py").write_text("from typing import TYPE_CHECKING\n\nif TYPE_CHECKING:\n    from .b import B\n")
    (pkg / "b.py").write_text("from .a import A\n")
    assert _cycles(_module_imports(tmp_path)) == [["core.a", "core.b"]]
    assert _cycles(_module_imports(tmp_path, type_checking=False)) == []


def test_no_import_cycles():
    """No module imports, directly or through others, a module that imports it back: inside a
    package or across packages, at module level, inside a function or for type checking only."""
    cycles = _cycles(_module_imports(ROOT))
    assert cycles == [], "import cycles: " + "; ".join(" <-> ".join(c) for c in cycles)


# who may import an entry point: cli builds the parser from the commands and starts the app;
# the bench's `tui` section (dozer_tui.tui.bench) measures the app itself
ENTRY_IMPORTERS = {"dozer_tui.cli": {"dozer_tui.__main__"},
                   "dozer_tui.tui.app": {"dozer_tui.cli", "dozer_tui.tui.bench"}}


def test_only_the_cli_imports_the_entry_points():
    """Screens, services and commands never reach back into cli, app or the commands."""
    graph = _module_imports(ROOT, type_checking=False)
    wrong = []
    for module, targets in graph.items():
        for target in targets:
            if target.startswith("dozer_tui.commands"):
                allowed = module == "dozer_tui.cli"
            elif target in ENTRY_IMPORTERS:
                allowed = module in ENTRY_IMPORTERS[target]
            else:
                continue
            if not allowed:
                wrong.append(f"{module} -> {target}")
    assert wrong == []


# The only ways from the headless program into the Textual app (dozer_tui.tui), both
# function-level imports: cli starts the app, and the bench's `tui` section, which measures the
# app, is reached through its one entry point `dozer_tui.tui.bench.bench_tui`
# (from `dozer_tui.benchmarks.sections.bench_tui`).
APP = "dozer_tui.tui"
INTO_THE_APP = {("dozer_tui.cli", "dozer_tui.tui.app"),
                ("dozer_tui.benchmarks.sections", "dozer_tui.tui.bench")}


def _in_app(module: str) -> bool:
    return module == APP or module.startswith(APP + ".")


def _ways_into_the_app(graph: dict[str, set[str]]) -> list[str]:
    """Each headless module that reaches the app other than through INTO_THE_APP, with the edge."""
    headless = [m for m in graph if not _in_app(m) and m != "dozer_tui.__main__"]
    wrong = []
    for start in headless:
        seen, todo = {start}, [start]
        while todo:
            module = todo.pop()
            for target in graph[module]:
                if (module, target) in INTO_THE_APP or target in seen:
                    continue
                if _in_app(target):
                    wrong.append(f"{start}: {module} -> {target}")
                    continue
                seen.add(target)
                todo.append(target)
    return sorted(wrong)


def test_nothing_headless_reaches_the_app():
    """No module of core, drivers or the headless dozer_tui imports the app package, directly or
    through others, at module level or inside a function; the two entries above excepted. A sweep
    worker (dozer_tui.experiments.run) is one of these modules."""
    graph = _module_imports(ROOT)
    assert {"dozer_tui.experiments.run", "dozer_tui.assembly", "dozer_tui.tui.app"} <= set(graph)
    wrong = _ways_into_the_app(graph)
    assert wrong == [], "headless modules reaching the app: " + "; ".join(wrong)


def test_the_app_check_sees_a_way_in():
    """The check is not vacuous: the entries it allows are real edges, and a headless module
    reaching the app through another one is found."""
    graph = _module_imports(ROOT)
    for module, target in INTO_THE_APP:
        assert target in graph[module], f"{module} no longer imports {target}: update INTO_THE_APP"
    bad = {"dozer_tui.assembly": {"dozer_tui.options"}, "dozer_tui.options": {"dozer_tui.tui.messages"},
           "dozer_tui.tui.messages": set()}
    assert _ways_into_the_app(bad) == ["dozer_tui.assembly: dozer_tui.options -> dozer_tui.tui.messages",
                                       "dozer_tui.options: dozer_tui.options -> dozer_tui.tui.messages"]


MAX_MODULE_LINES = 600


def long_modules_without_a_reason(root: Path) -> list[str]:
    """Project modules over MAX_MODULE_LINES lines whose docstring does not say why."""
    import ast

    out = []
    for pkg in ("core", "drivers", "dozer_tui"):
        for path in sorted((root / pkg).rglob("*.py")):
            text = path.read_text()
            if text.count("\n") <= MAX_MODULE_LINES:
                continue
            doc = ast.get_docstring(ast.parse(text)) or ""
            if f"Longer than {MAX_MODULE_LINES} lines:" not in doc:
                out.append(f"{path.relative_to(root)} ({text.count(chr(10))} lines)")
    return out


def test_a_module_over_600_lines_says_why(tmp_path):
    assert long_modules_without_a_reason(ROOT) == []
    # the check sees one: a long module without the line, then with it
    (tmp_path / "core").mkdir()
    long = tmp_path / "core" / "long.py"
    long.write_text('"""A long module."""\n' + "x = 1\n" * MAX_MODULE_LINES)
    assert long_modules_without_a_reason(tmp_path) == ["core/long.py (601 lines)"]
    long.write_text('"""A long module.\n\nLonger than 600 lines: a test.\n"""\n' + "x = 1\n" * 600)
    assert long_modules_without_a_reason(tmp_path) == []
