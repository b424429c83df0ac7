"""rcm_sim_node: the simulator node and its ROS-free core (episode serving, move validation, results)."""
