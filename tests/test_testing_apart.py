"""The test doubles stay apart: no product module imports ``daq.testing``, and the NI test
server's simulated chassis works without gRPC (only its RPC glue imports it)."""

import ast
import json
import subprocess
import sys
from pathlib import Path

from tests.needs import need

ROOT = Path(__file__).resolve().parents[1]
TESTING = ROOT / "daq" / "testing"
PRODUCT_FILES = sorted(p for top in ("app", "daq", "analysis") for p in (ROOT / top).rglob("*.py")
                       if TESTING not in p.parents)
NI_SERVER = TESTING / "ni_server"
RPC_GLUE = ("__init__", "__main__", "grpc_server", "grpc_servicer")
CHASSIS_MODULES = sorted(p.stem for p in NI_SERVER.glob("*.py") if p.stem not in RPC_GLUE)
GRPC_MODULES = ("grpc", "nidaqmx._stubs", "session_pb2")


def imported_modules(source: str, module: str) -> set[str]:
    """Every module that the source of ``module`` (dotted name) imports, relative imports
    resolved, with ``from m import n`` counted as both ``m`` and ``m.n``."""
    package = module.split(".")[:-1]
    found = set()
    for node in ast.walk(ast.parse(source, filename=module)):
        if isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = package[:len(package) - node.level + 1] if node.level else []
            imported = ".".join([*base, *([node.module] if node.module else [])])
            found.add(imported)
            found.update(f"{imported}.{alias.name}" for alias in node.names)
    return found


def imports_of(path: Path) -> set[str]:
    name = ".".join(path.relative_to(ROOT).with_suffix("").parts).removesuffix(".__init__")
    return imported_modules(path.read_text(encoding="utf-8"), name)


def within(name: str, package: str) -> bool:
    return name == package or name.startswith(f"{package}.")


def test_no_product_module_imports_the_test_doubles():
    assert len(PRODUCT_FILES) > 50
    offenders = {str(p.relative_to(ROOT)): sorted(m for m in imports_of(p)
                                                  if within(m, "daq.testing"))
                 for p in PRODUCT_FILES}
    assert {f: m for f, m in offenders.items() if m} == {}


def test_the_import_scan_sees_every_form_of_import():
    assert "daq.testing.ni_server.grpc_server.SimulatedDaqmxServer" in imports_of(
        ROOT / "tests" / "test_ni_bench.py")
    assert "daq.testing.ni_server" in imported_modules("import daq.testing.ni_server", "app.x")
    assert "daq.testing" in imported_modules("from daq import testing", "app.x")
    nested = "def later():\n    from ..testing import ni_server\n"
    assert "daq.testing.ni_server" in imported_modules(nested, "daq.sub.module")
    assert "daq.sub.ni" in imported_modules("from . import ni", "daq.sub.module")


def test_the_simulated_chassis_imports_no_grpc():
    need("nidaqmx")  # the chassis speaks DAQmx's constants and error codes
    assert {"chassis", "sample_stream"} <= set(CHASSIS_MODULES)
    for name in CHASSIS_MODULES:
        imports = imports_of(NI_SERVER / f"{name}.py")
        assert not [m for m in imports if any(within(m, g) for g in GRPC_MODULES)], name
    code = ("import sys, json\n"
            + "".join(f"import daq.testing.ni_server.{name}\n" for name in CHASSIS_MODULES)
            + f"print(json.dumps(sorted(m for m in sys.modules if any(m == g or "
              f"m.startswith(g + '.') for g in {GRPC_MODULES!r}))))")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          cwd=ROOT, check=True, timeout=120)
    assert json.loads(done.stdout) == []
