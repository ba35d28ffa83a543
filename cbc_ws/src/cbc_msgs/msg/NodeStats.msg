# Compute statistics of one node over a window, for the onboard-statistics table.

std_msgs/Header header
string node_name                     # fully qualified node name
uint32 count                         # callbacks measured in the window
float32 compute_median_ms            # median compute time per callback, ms
float32 compute_p95_ms               # 95th percentile, ms
float32 cpu_share                    # process CPU time / wall time over the window (1.0 = one core)
