"""The console scripts of cbc_estimation (setup.py): each is a node module's main, run after
the module is imported with SIGINT and SIGTERM held (cbc_sim.node_start says why)."""

from cbc_sim.node_start import node_main


estimator_node = node_main("cbc_estimation.estimator_node")
