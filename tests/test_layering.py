"""Who may import what: the layering the packages' docstrings promise, checked.

* The sim core (``sim/*.py``; not the :mod:`sim.sitl` subpackage of simulated autopilots) does
  no network I/O: it imports no sockets, no asyncio, no MAVLink, no Zenoh.
* A boat's detector or a viewer imports the wire format (:mod:`planner.messages`) and the bus
  client (:mod:`planner.bus_client`) with pydantic and zenoh alone: not the policies, the sim,
  the planner's geometry, torch, scipy, numpy or pymavlink.

Imports are checked in a fresh interpreter (``sys.modules`` of this one holds everything the
other tests loaded), and the sim core's own imports also by reading its source, since a library
it uses may load the same standard modules itself.
"""

from __future__ import annotations

import ast
import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SIM = ROOT / "sim"
CORE_FILES = sorted(p for p in SIM.glob("*.py"))
CORE_MODULES = ["sim"] + [f"sim.{p.stem}" for p in CORE_FILES if p.stem != "__init__"]

NETWORK = frozenset({"socket", "selectors", "ssl", "asyncio", "pymavlink", "zenoh", "mavsdk",
                     "serial"})
"""What the sim core must not import: network and event-loop modules, MAVLink, Zenoh."""

FROM_LIBRARIES = frozenset({"socket", "selectors"})
"""What the sim core's libraries load of NETWORK themselves, measured: scipy imports
``subprocess`` (which imports ``selectors``) in ``scipy._lib._testutils``, and scipy.ndimage
and gymnasium reach ``socket`` through the standard library (``email.utils`` for package
metadata, ``multiprocessing``). Only these are let through at run time; the source scan below
still refuses them in the sim core itself."""


def _loaded_after(code: str) -> dict:
    """Run ``code`` in a fresh interpreter; it must print one JSON object as its last line."""
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         cwd=ROOT, timeout=120, check=False)
    assert out.returncode == 0, out.stderr
    return json.loads(out.stdout.strip().splitlines()[-1])


def _imports(path: Path) -> set[str]:
    """Every module ``path`` imports anywhere (also inside functions), as absolute names."""
    package = "sim"
    found: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:  # relative: within sim (the core files sit at its top)
                base = ".".join([package, *(node.module.split(".") if node.module else [])])
                found.add(base)
                found.update(f"{base}.{alias.name}" for alias in node.names)
            else:
                found.add(node.module or "")
    return found


def _third_party(names: set[str]) -> set[str]:
    return {n for n in names
            if n.split(".")[0] not in sys.stdlib_module_names and n.split(".")[0] != "sim"}


def _forbidden(name: str, roots: frozenset[str]) -> bool:
    return name.split(".")[0] in roots


@pytest.mark.parametrize("path", CORE_FILES, ids=lambda p: p.name)
def test_no_sim_core_module_imports_network_or_mavlink_code(path: Path) -> None:
    imports = _imports(path)
    assert not {n for n in imports if _forbidden(n, NETWORK)}, f"{path.name} does network I/O"
    assert not {n for n in imports if n == "sim.sitl" or n.startswith("sim.sitl.")}, (
        f"{path.name} imports the simulated autopilots (sim.sitl)")


def test_importing_the_sim_core_loads_no_sockets_asyncio_or_mavlink() -> None:
    libraries = sorted(set().union(*(_third_party(_imports(p)) for p in CORE_FILES)))
    assert "numpy" in libraries and "scipy.ndimage" in libraries  # the scan sees them
    code = f"""
import importlib, json, sys
network = {sorted(NETWORK)!r}
def loaded():
    return sorted(m for m in sys.modules if m.split(".")[0] in network)
for name in {libraries!r}:
    importlib.import_module(name)
from_libraries = loaded()
for name in {CORE_MODULES!r}:
    importlib.import_module(name)
print(json.dumps({{"libraries": from_libraries, "after": loaded(),
                  "sitl": sorted(m for m in sys.modules if m.startswith("sim.sitl"))}}))
"""
    got = _loaded_after(code)
    assert set(got["libraries"]) <= FROM_LIBRARIES, (
        f"the sim core's libraries now load {got['libraries']}: check who, then FROM_LIBRARIES")
    assert got["after"] == got["libraries"], "importing the sim core loaded network modules"
    assert got["sitl"] == []


LIGHT_IMPORT = """
import json, sys, time
from planner.bus_client import (BusConfig, BusKeys, DetectionPublisher, LatestFleet,
                                LatestModel, LatestPlan, open_session)
from planner.messages import DetectionMsg, GridInfo, ModelMsg, Run

# A detector's and a viewer's work, without a network: build, encode, decode.
frame = DetectionMsg(vehicle="scout-1", run="r1", seq=0, stamp=time.time(),
                     detections=[{"lat": 50.35, "lon": -4.12, "confidence": 0.8}])
assert DetectionMsg.decode(frame.encode()) == frame
grid = GridInfo(shape=[2, 3], cell_size_m=5.0, epsg=32630, origin_easting=420000.0,
                origin_northing=5578000.0, cell00_lat=50.349, cell00_lon=-4.146)
model = ModelMsg.build(run=Run.new(), version=1, step=0, site="basin", grid=grid,
                       counts=[[0, 1, 2], [3, 4, 5]], coverage=[[1, 1, 0], [0, 1, 1]])
assert ModelMsg.decode(model.encode()) == model
config = BusConfig(mode="client", connect=["tcp/127.0.0.1:7447"], site="basin")
keys = BusKeys(config.key_prefix)
assert keys.detections("scout-1") == "trashfleet/basin/vehicles/scout-1/detections"
print(json.dumps(sorted(sys.modules)))
"""

HEAVY = ("policies", "scipy", "torch", "pymavlink", "shapely", "pyproj", "numpy",
         "mavsdk", "matplotlib", "gymnasium", "cryptography", "yaml")
"""Not for a detector or a viewer: the planner's policies, world and geometry, MAVLink."""

LIGHT_PROJECT_MODULES = {
    "planner", "planner.messages", "planner.site_schema", "planner.bus_client",
    "planner.bus_security", "planner.detection_inbox", "bridge", "bridge.reject_log", "sim",
    "sim.team"}
"""All of this project a detector or viewer loads (bus_security: the login settings; the
bridge's stdlib-only drop counter; the stdlib-only team type). The sim's world (numpy, scipy)
stays out: HEAVY names numpy and scipy."""


def test_a_detector_or_viewer_imports_the_bus_client_and_messages_alone() -> None:
    modules = set(_loaded_after(LIGHT_IMPORT))
    heavy = sorted(m for m in modules if _forbidden(m, frozenset(HEAVY)))
    assert heavy == [], f"the bus client or the messages load {heavy}"
    project = {m for m in modules if m.split(".")[0] in ("planner", "bridge", "policies", "sim")}
    assert project <= LIGHT_PROJECT_MODULES, sorted(project - LIGHT_PROJECT_MODULES)
    assert "zenoh" in modules and "pydantic" in modules


def test_the_wire_format_alone_needs_no_zenoh() -> None:
    modules = set(_loaded_after(
        "import json, sys, planner.messages; print(json.dumps(sorted(sys.modules)))"))
    unwanted = sorted(m for m in modules
                      if _forbidden(m, frozenset({*HEAVY, "zenoh", "asyncio", "bridge"})))
    assert unwanted == []
