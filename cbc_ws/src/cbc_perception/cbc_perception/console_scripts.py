"""The console scripts of cbc_perception (setup.py): each is a node module's main, run after
the module is imported with SIGINT and SIGTERM held (cbc_sim.node_start says why)."""

from cbc_sim.node_start import node_main


stitcher_node = node_main("cbc_perception.stitcher_node")
detector_node = node_main("cbc_perception.detector_node")
attention_node = node_main("cbc_perception.attention_node")
