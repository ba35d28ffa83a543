"""robot_stack: one robot's five nodes (stitcher, detector, attention, estimator, controller)
in one process and one executor: fewer processes on small machines, same topics.

    ros2 run cbc_policy robot_stack --ros-args -r __ns:=/robot_1 --params-file robot_1.yaml

Give per-node values in a params file with one section per node (/robot_1/detector,
/robot_1/attention, ...), as `cbc launch --single-process` writes: the detector and the
attention node both call their model file `model`.
"""

from __future__ import annotations

from cbc_estimation.estimator_node import EstimatorNode
from cbc_perception.attention_node import AttentionNode
from cbc_perception.detector_node import DetectorNode
from cbc_perception.stitcher_node import StitcherNode

from cbc_sim.node_runtime import run_nodes

from .controller_node import ControllerNode


def main(args=None) -> int:
    return run_nodes([StitcherNode, DetectorNode, AttentionNode, EstimatorNode, ControllerNode], args)


if __name__ == "__main__":
    raise SystemExit(main())
