"""The package layout's rules (docs/architecture.md), read from the source with ``ast``.

Each rule names what it protects; a failure lists every offending import or line, with
the module and line number, so it says what to move where.
"""

from __future__ import annotations

import ast
from pathlib import Path
from typing import Iterator, NamedTuple

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "softnash_study"
MAX_LINES = 500
GROUND_FLOOR = {"errors", "records", "clock", "ids", "__init__", "__main__"}


class Import(NamedTuple):
    module: str  # the importing module, dotted, e.g. "session.runner"
    target: str  # the imported module, dotted, without "softnash_study.", e.g. "simulator.batch"
    line: int


def _modules() -> list[Path]:
    return sorted(p for p in PACKAGE.rglob("*.py") if "__pycache__" not in p.parts)


def _dotted(path: Path) -> str:
    """``session.runner`` for softnash_study/session/runner.py (a file elsewhere: its stem)."""
    if not path.is_relative_to(PACKAGE):
        return path.stem
    return ".".join(path.relative_to(PACKAGE).with_suffix("").parts)


def _where(path: Path) -> str:
    return str(path.relative_to(PACKAGE.parent)) if path.is_relative_to(PACKAGE) else str(path)


def _imports(path: Path) -> Iterator[Import]:
    """Every import of the package's own modules in ``path`` (also those inside functions)."""
    module = _dotted(path)
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, ast.Import):
            for a in node.names:
                if a.name.startswith("softnash_study."):
                    yield Import(module, a.name[len("softnash_study."):], node.lineno)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            if node.module == "softnash_study":
                for a in node.names:  # from softnash_study import storage
                    yield Import(module, a.name, node.lineno)
            elif node.module.startswith("softnash_study."):
                yield Import(module, node.module[len("softnash_study."):], node.lineno)


def _external(path: Path) -> Iterator[tuple[str, int]]:
    """Top-level names of the third-party and standard modules ``path`` imports."""
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, ast.Import):
            for a in node.names:
                yield a.name.split(".")[0], node.lineno
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            yield node.module.split(".")[0], node.lineno


ALL_IMPORTS = [imp for p in _modules() for imp in _imports(p)]


def _room(dotted: str) -> str:
    return dotted.split(".")[0]


def _violations(source_rooms, forbidden_rooms, *, except_modules=()) -> list[str]:
    return [f"softnash_study/{i.module.replace('.', '/')}.py:{i.line} imports {i.target}"
            for i in ALL_IMPORTS
            if _room(i.module) in source_rooms and i.module not in except_modules
            and _room(i.target) in forbidden_rooms]


def test_the_rules_see_the_imports():
    """The scan finds the package's imports, so an empty list below means something."""
    assert len(_modules()) > 50
    assert Import("session.runner", "session.ui", 0)._replace(line=0) in [i._replace(line=0) for i in ALL_IMPORTS]
    assert any(i.module == "devices.sim" and _room(i.target) == "simulator" for i in ALL_IMPORTS)


def test_session_never_imports_the_simulator():
    """The sim device owns its simulated participant; the session only hands a device the target and the mode."""
    assert _violations({"session"}, {"simulator"}) == []


def test_the_hardware_loop_loads_no_simulator_code():
    """servo/ and the real devices (everything in devices/ but sim.py) never import simulator/."""
    assert _violations({"servo", "devices"}, {"simulator"}, except_modules={"devices.sim"}) == []


def test_the_simulator_knows_no_session():
    """The study simulator runs trials without the session runner or the CLI."""
    assert _violations({"simulator"}, {"session", "cli"}) == []


def test_the_simulator_knows_no_device():
    """The simulated world (simulator/world.py) is the simulator's own; the sim device wraps it, not the reverse."""
    assert _violations({"simulator"}, {"devices"}) == []


def test_storage_knows_neither_sessions_nor_analysis():
    assert _violations({"storage"}, {"session", "analysis", "simulator", "cli"}) == []


def test_analysis_reads_files_only_through_storage():
    """No h5py in analysis/: a participant file is read with storage.read_participant."""
    bad = [f"{_where(p)}:{line}" for p in _modules() if _dotted(p).startswith("analysis.")
           for name, line in _external(p) if name == "h5py"]
    assert bad == []


def test_the_ground_floor_imports_only_the_ground_floor():
    """errors, records, clock and ids are what every room may import; they import no room."""
    bad = [f"{i.module}:{i.line} imports {i.target}" for i in ALL_IMPORTS
           if "." not in i.module and i.module in GROUND_FLOOR - {"__main__"} and _room(i.target) not in GROUND_FLOOR]
    assert bad == []


def test_config_imports_nothing_above_it():
    """The protocol, schedules and targets are read by everyone: no servo, simulator, session or analysis code."""
    assert _violations({"config"}, {"servo", "simulator", "session", "analysis", "cli", "display"}) == []


def _constants(path: Path) -> Iterator[tuple[str, int]]:
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, ast.Constant) and isinstance(node.value, str):
            yield node.value, node.lineno


def _calls(path: Path) -> Iterator[tuple[str, int]]:
    """``a.b`` for every call ``a.b(...)`` (``x.y.b`` for ``x.y.b(...)``)."""
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute):
            yield ast.unparse(node.func), node.lineno


def _stamp_problems(paths) -> list[str]:
    return [f"{_where(p)}:{line} calls {name}" for p in paths if _dotted(p) != "clock"
            for name, line in _calls(p) if name.endswith("datetime.now") or name.endswith(".isoformat")
            or name in ("time.strftime", "time.ctime")]


def _id_rule_problems(paths) -> list[str]:
    return [f"{_where(p)}:{line}" for p in paths if _dotted(p) != "ids"
            for text, line in _constants(p) if "A-Za-z0-9_-]" in text or "{1,64}" in text]


def test_one_clock_stamp():
    """Every time written (files, events, reports) comes from clock.now_iso: no other module formats "now"."""
    assert _stamp_problems(_modules()) == []


def test_one_participant_id_rule():
    """The ID rule is ids.PARTICIPANT_ID; no other module holds a pattern of it (a copy drifts: two length limits)."""
    assert _id_rule_problems(_modules()) == []


def test_the_copy_checks_catch_a_copy(tmp_path):
    """Not vacuous: a module that stamps its own time and checks IDs its own way fails both."""
    bad = tmp_path / "copies.py"
    bad.write_text("import datetime as _dt, re\nSTAMP = _dt.datetime.now().astimezone().isoformat()\n"
                   "PID = re.compile(r'^[A-Za-z0-9_-]{1,32}$')\n")
    assert len(_stamp_problems([bad])) == 2 and len(_id_rule_problems([bad])) == 1


def test_the_library_never_imports_typer():
    bad = [f"{_where(p)}:{line}" for p in _modules() if _room(_dotted(p)) != "cli"
           for name, line in _external(p) if name == "typer"]
    assert bad == []


def _cli_problems(path: Path) -> list[str]:
    """Maths, device construction or a loop that drives something, in a CLI module."""
    tree = ast.parse(path.read_text(), filename=str(path))
    where = _where(path)
    out = [f"{where}:{line} imports {name}" for name, line in _external(path)
           if name in {"numpy", "scipy", "h5py", "numba", "pandas", "statsmodels"}]
    out += [f"{where}:{i.line} imports {i.target}" for i in _imports(path)
            if i.target.startswith("devices.") and i.target not in {"devices.factory", "devices.check"}]
    for node in ast.walk(tree):
        if isinstance(node, ast.While):
            out.append(f"{where}:{node.lineno} has a while loop")
        if isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute) and node.func.attr in {
                "send_force", "prepare_trial", "make_device", "open_device", "check_device"}:
            out.append(f"{where}:{node.lineno} calls .{node.func.attr}() (device work belongs in the library)")
        if isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and node.func.id in {
                "make_device", "open_device", "device_class"}:
            out.append(f"{where}:{node.lineno} constructs a device")
    return out


@pytest.mark.parametrize("path", [p for p in _modules() if _room(_dotted(p)) == "cli"], ids=lambda p: p.name)
def test_cli_modules_are_thin(path):
    """A CLI module parses, makes one library call and prints; no numpy maths, no device construction, no loop
    that drives a device (loops that print a table's rows are fine)."""
    assert _cli_problems(path) == []


def test_the_cli_check_catches_what_it_forbids(tmp_path):
    """The CLI check is not vacuous: a module with numpy maths, a device and a servo loop fails it."""
    bad = tmp_path / "cmd_bad.py"
    bad.write_text("import numpy as np\nfrom softnash_study.devices.sim import SimDevice\n"
                   "def f(dev):\n    while True:\n        dev.send_force(np.zeros(3))\n")
    problems = "\n".join(_cli_problems(bad))
    for part in ("imports numpy", "imports devices.sim", "while loop", ".send_force()"):
        assert part in problems


@pytest.mark.parametrize("path", _modules(), ids=lambda p: str(p.relative_to(PACKAGE)))
def test_no_module_is_over_500_lines(path):
    n = len(path.read_text().splitlines())
    assert n <= MAX_LINES, f"{_where(path)} has {n} lines (at most {MAX_LINES}): split it by job"
