"""rcm_navigator_node: the navigator node and its ROS-free core, the decider."""
