"""The console scripts of cbc_policy (setup.py): each is a node module's main, run after
the module is imported with SIGINT and SIGTERM held (cbc_sim.node_start says why)."""

from cbc_sim.node_start import node_main


controller_node = node_main("cbc_policy.controller_node")
robot_stack = node_main("cbc_policy.robot_stack")
