"""The console scripts of cbc_sim (setup.py): each is a node module's main, run after
the module is imported with SIGINT and SIGTERM held (cbc_sim.node_start says why)."""

from .node_start import node_main


sim_node = node_main("cbc_sim.sim_node")
recorder_node = node_main("cbc_sim.recorder_node")
player_node = node_main("cbc_sim.player_node")
