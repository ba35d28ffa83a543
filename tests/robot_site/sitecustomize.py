"""Test-only start-up hook: the robot node processes cannot import what a robot lacks.

A robot with ROS 2 Jazzy from apt gets the exec_depends of the packages' package.xml files
(numpy, OpenCV, YAML, SciPy, filterpy, onnxruntime) and nothing else of the development set.
A test puts this folder first on PYTHONPATH (conftest.robot_site_env); in a process whose
executable is one of the robot nodes (or robot_stack, all five in one), importing a module of
NOT_ON_A_ROBOT then fails as it would there, and the process appends its name and pid to the
file named by CBC_TEST_ROBOT_IMPORTS_LOG, so that the test sees the hook ran.
"""

import importlib.abc
import os
import sys

ROBOT_NODES = {"stitcher_node", "detector_node", "attention_node", "estimator_node", "controller_node",
               "robot_stack"}                     # the five in one process (cbc launch --single-process)
NOT_ON_A_ROBOT = {"torch", "onnx", "rosbags", "matplotlib", "tqdm"}     # requirements.txt less the robot's


class NotOnARobot(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in NOT_ON_A_ROBOT:
            raise ImportError(f"{name} is not installed on a robot (tests/robot_site)")
        return None


_executable = os.path.basename(sys.argv[0]) if sys.argv and sys.argv[0] else ""
if _executable in ROBOT_NODES:
    sys.meta_path.insert(0, NotOnARobot())
    _log = os.environ.get("CBC_TEST_ROBOT_IMPORTS_LOG")
    if _log:
        with open(_log, "a") as f:
            f.write(f"{_executable} {os.getpid()}\n")
