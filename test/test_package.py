"""The package is a valid ament_python ROS 2 package: package.xml per catkin_pkg, setup.py with a console
script per node, setup.cfg script dirs for `ros2 run`, and the data files it needs at run time."""
from __future__ import annotations

import ast
import configparser
import runpy
from pathlib import Path

import setuptools
from catkin_pkg.package import parse_package
from conftest import REPO

EXEC_DEPENDS = {"rclpy", "std_msgs", "sensor_msgs", "geometry_msgs", "trajectory_msgs", "std_srvs", "rosgraph_msgs"}


def setup_kwargs(monkeypatch) -> dict:
    """The keyword arguments setup.py passes to setuptools.setup (setup.py is run, not parsed)."""
    captured = {}
    monkeypatch.setattr(setuptools, "setup", lambda **kw: captured.update(kw))
    monkeypatch.chdir(REPO)
    runpy.run_path(str(REPO / "setup.py"), run_name="__main__")
    return captured


def node_modules() -> list[str]:
    """The node modules that exist: rvt_ros/ros/nodes/<name>_node.py."""
    return sorted(p.stem for p in (REPO / "rvt_ros" / "ros" / "nodes").glob("*_node.py"))


def test_package_xml_is_valid_format_3_ament_python():
    package = parse_package(str(REPO / "package.xml"))
    package.validate()  # raises InvalidPackage (e.g. a maintainer e-mail catkin_pkg rejects)
    assert package.package_format == 3
    assert package.name == "rvt_ros"
    assert package.get_build_type() == "ament_python"
    assert EXEC_DEPENDS <= {d.name for d in package.exec_depends}
    assert package.maintainers and package.licenses


def test_setup_py_has_a_console_script_per_node(monkeypatch):
    kw = setup_kwargs(monkeypatch)
    assert kw["name"] == "rvt_ros"
    assert kw["version"] == parse_package(str(REPO / "package.xml")).version  # one version, two manifests
    scripts = {}
    for entry in kw["entry_points"]["console_scripts"]:
        name, target = (s.strip() for s in entry.split("="))
        scripts[name] = target
    assert scripts["rvt-ros"] == "rvt_ros.cli:main"
    nodes = node_modules()
    assert {"sim_node", "camera_node"} <= set(nodes)
    for node in nodes:
        assert scripts.get(node) == f"rvt_ros.ros.nodes.{node}:main", f"setup.py has no console script for {node}"


def test_every_node_module_has_main_and_runs_as_a_module():
    for node in node_modules():
        tree = ast.parse((REPO / "rvt_ros" / "ros" / "nodes" / f"{node}.py").read_text())
        functions = {n.name for n in tree.body if isinstance(n, ast.FunctionDef)}
        assert "main" in functions, f"{node} has no main()"
        guards = [n for n in tree.body if isinstance(n, ast.If) and "__main__" in ast.unparse(n.test)]
        assert guards, f"{node} lacks `if __name__ == \"__main__\": main()` (tests run `python -m`)"


def test_setup_cfg_puts_scripts_where_ros2_run_looks():
    cfg = configparser.ConfigParser()
    cfg.read(REPO / "setup.cfg")
    assert cfg["develop"]["script_dir"] == "$base/lib/rvt_ros"
    assert cfg["install"]["install_scripts"] == "$base/lib/rvt_ros"


def test_data_files_and_package_data(monkeypatch):
    kw = setup_kwargs(monkeypatch)
    data = {dest: files for dest, files in kw["data_files"]}
    assert data["share/ament_index/resource_index/packages"] == ["resource/rvt_ros"]
    assert (REPO / "resource" / "rvt_ros").is_file()
    assert "package.xml" in data["share/rvt_ros"]
    package_data = kw["package_data"]["rvt_ros"]
    assert "config/*.xml" in package_data and "profiles/*.yaml" in package_data
    assert "learning/evaluate/held_out_wordings/*.yaml" in package_data and "learning/evaluate/*.yaml" in package_data
    assert (REPO / "rvt_ros" / "config" / "fastdds.xml").is_file()
    assert (REPO / "rvt_ros" / "profiles" / "sim_cameras.yaml").is_file()
    schemas = sorted(Path(p).name for p in data.get("share/rvt_ros/msg_schemas", []))
    assert schemas == sorted(p.name for p in (REPO / "msg_schemas").glob("*.json"))
