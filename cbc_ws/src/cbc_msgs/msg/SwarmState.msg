# Ground truth of a whole swarm at one instant, from the simulator or a
# motion-capture system.

std_msgs/Header header               # frame_id: world
RobotState[] robots
# True interaction graph (agent_ids in the same order as robots); num_agents = 0
# when the graph is not known (for example from motion capture).
InteractionGraph graph
