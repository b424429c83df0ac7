"""rcm_critic_node: the critic node and its ROS-free core, the trajectory scorer."""
