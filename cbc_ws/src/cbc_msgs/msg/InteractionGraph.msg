# A directed interaction graph over N agents at one instant.
# Edge i -> j means: agent i takes agent j into its action.

std_msgs/Header header               # frame_id: world (or the frame the trajectories were in)
uint32 num_agents                    # N
uint32[] agent_ids                   # length N; agent_ids[k] is robot id of row/column k
# Row-major N x N, edge_probability[i*N + j] = probability that agent i takes
# agent j into its action, [0, 1]; the diagonal is 0.
float32[] edge_probability
# Optional hard decision, same layout (0/1); empty when only probabilities are known.
uint8[] edges
