"""The workspace's layout as the packages declare it (docs/architecture.md): every import a package's
modules make is declared in its package.xml, the robot-side nodes never reach the simulator or the
world generator, rclpy stays in the node and bringup modules, shared constants have one home, and
nothing points outside the repository."""

from __future__ import annotations

import ast
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SRC = ROOT / "src"
# import name -> the rosdep key (or workspace / ROS package) a package.xml declares for it
THIRD_PARTY = {"numpy": "python3-numpy", "scipy": "python3-scipy", "h5py": "python3-h5py", "torch": "python3-pytorch",
               "matplotlib": "python3-matplotlib", "yaml": "python3-yaml", "tqdm": "python3-tqdm",
               "rosbags": "python3-rosbags", "setuptools": None}
ROBOT_SIDE = ("rcm_navigator_node", "rcm_critic_node")
SIMULATION_SIDE = {"rcm_sim_node", "rcm_world"}
# module paths (relative to src/) allowed to import rclpy besides *_node.py and the bringup package:
# the nodes' shared ROS glue (parameter declaration / main loop, QoS profiles)
ROS_GLUE = {"rcm_interfaces_py/rcm_interfaces_py/runner.py", "rcm_interfaces_py/rcm_interfaces_py/topics.py"}
SHARED_CONSTANTS = {"STOP", "ORIENT_DIM", "NUM_VIEWS", "SPLITS", "SUCCESS_DISTANCE", "DEFAULT_MAX_STEPS",
                    "MAX_FEATURE_DIM", "EVAL_CHUNK", "SUCCESS_RADIUS_M"}


def _packages() -> dict[str, dict]:
    out = {}
    for xml in sorted(SRC.glob("*/package.xml")):
        root = ET.parse(xml).getroot()
        deps = {e.text.strip() for tag in ("depend", "exec_depend", "build_depend") for e in root.iter(tag)}
        build_type = root.find("export/build_type").text.strip()
        out[root.find("name").text.strip()] = {"dir": xml.parent, "deps": deps, "build_type": build_type}
    return out


def _imports(path: Path) -> set[str]:
    """Top-level names of every absolute import in a module (nested and lazy ones included)."""
    names = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            names |= {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names.add(node.module.split(".")[0])
    return names


def _modules(pkg: dict) -> list[Path]:
    return sorted(p for p in pkg["dir"].rglob("*.py") if "build" not in p.relative_to(pkg["dir"]).parts[:1])


def _closure(packages: dict, name: str) -> set[str]:
    seen, todo = set(), [name]
    while todo:
        for dep in packages.get(todo.pop(), {}).get("deps", ()):
            if dep in packages and dep not in seen:
                seen.add(dep)
                todo.append(dep)
    return seen


PACKAGES = _packages()


def test_the_expected_packages_exist() -> None:
    assert set(PACKAGES) == {"rcm_core", "rcm_world", "rcm_interfaces_py", "rcm_sim_node", "rcm_navigator_node",
                             "rcm_critic_node", "rcm_bringup", "rcm_trainer", "rcm_msgs"}
    assert PACKAGES["rcm_msgs"]["build_type"] == "ament_cmake"


@pytest.mark.parametrize("name", sorted(n for n, p in PACKAGES.items() if p["build_type"] == "ament_python"))
def test_every_import_is_declared(name: str) -> None:
    pkg = PACKAGES[name]
    undeclared = []
    for module in _modules(pkg):
        for imp in _imports(module):
            if imp == name or imp in sys.stdlib_module_names or imp == "__future__":
                continue
            key = THIRD_PARTY.get(imp, imp)
            if key is not None and key not in pkg["deps"]:
                undeclared.append(f"{module.relative_to(SRC)} imports {imp} (declare {key})")
    assert not undeclared, "\n".join(undeclared)


def test_declared_workspace_dependencies_are_used() -> None:
    """No stale <exec_depend> on a workspace package (bringup declares what it starts, as processes)."""
    for name, pkg in PACKAGES.items():
        if pkg["build_type"] != "ament_python" or name == "rcm_bringup":
            continue
        used = set().union(*(_imports(m) for m in _modules(pkg)))
        stale = {d for d in pkg["deps"] if d in PACKAGES and d not in used}
        assert not stale, f"{name} declares {stale} but never imports them"


def test_robot_side_nodes_stand_beside_the_simulator() -> None:
    for name in ROBOT_SIDE:
        assert not _closure(PACKAGES, name) & SIMULATION_SIDE, name
        for module in _modules(PACKAGES[name]):
            assert not _imports(module) & SIMULATION_SIDE, module
    # and the core stands on nothing of the workspace
    assert _closure(PACKAGES, "rcm_core") == set()


def test_bringup_declares_every_package_it_starts() -> None:
    from rcm_bringup.launch import MODULES

    started = {module.split(".")[0] for module in MODULES.values()}
    assert started - {"rcm_bringup"} <= PACKAGES["rcm_bringup"]["deps"]


def test_rclpy_only_in_node_and_bringup_modules() -> None:
    offenders = []
    for name, pkg in PACKAGES.items():
        for module in _modules(pkg):
            rel = str(module.relative_to(SRC))
            allowed = module.name.endswith("_node.py") or name == "rcm_bringup" or rel in ROS_GLUE
            if "rclpy" in _imports(module) and not allowed:
                offenders.append(rel)
    assert not offenders
    assert "rclpy" not in PACKAGES["rcm_core"]["deps"] | PACKAGES["rcm_world"]["deps"] | \
        PACKAGES["rcm_trainer"]["deps"]


def test_shared_constants_have_one_home() -> None:
    homes: dict[str, list[str]] = {}
    for pkg in PACKAGES.values():
        for module in _modules(pkg):
            for node in ast.parse(module.read_text()).body:
                targets = node.targets if isinstance(node, ast.Assign) else \
                    [node.target] if isinstance(node, ast.AnnAssign) else []
                for t in targets:
                    if isinstance(t, ast.Name) and t.id in SHARED_CONSTANTS:
                        homes.setdefault(t.id, []).append(str(module.relative_to(SRC)))
    assert all(v == ["rcm_core/rcm_core/conventions.py"] for v in homes.values()), homes


def test_one_module_per_name() -> None:
    names: dict[str, list[Path]] = {}
    for pkg in PACKAGES.values():
        for module in _modules(pkg):
            if module.name not in ("__init__.py", "setup.py"):
                names.setdefault(module.name, []).append(module)
    assert {k: v for k, v in names.items() if len(v) > 1} == {}


def test_setup_scripts_do_not_edit_sys_path() -> None:
    for pkg in PACKAGES.values():
        setup = pkg["dir"] / "setup.py"
        if setup.exists():
            assert "sys.path" not in setup.read_text(), setup


def test_nothing_refers_outside_the_repository() -> None:
    files = subprocess.run(["git", "ls-files"], cwd=ROOT, capture_output=True, text=True, check=True).stdout.split()
    bad = []
    for rel in files:
        path = ROOT / rel
        if path.suffix in (".pt", ".png", ".mcap") or not path.is_file() or path == Path(__file__):
            continue
        text = path.read_text(errors="ignore")
        bad += [f"{rel}: {w}" for w in ("R2R_REFERENCE", "ROS2_NOTES", "../shared") if w in text]
    assert not bad, bad


def test_docs_cited_by_docstrings_exist() -> None:
    import re

    cited = set()
    for pkg in PACKAGES.values():
        for module in _modules(pkg):
            cited |= set(re.findall(r"docs/[\w./-]+\.md", module.read_text()))
    assert cited, "the modules cite their docs"
    missing = sorted(c for c in cited if not (ROOT / c).is_file())
    assert not missing, missing


def test_bench_scripts_import_the_packages_not_each_other() -> None:
    bench = {p.stem for p in (ROOT / "bench").glob("*.py")}
    for script in (ROOT / "bench").glob("*.py"):
        assert not _imports(script) & bench, script
