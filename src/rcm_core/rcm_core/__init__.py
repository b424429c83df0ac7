"""rcm_core: the ROS-free core of the RCM navigation stack.

The R2R formats and data layer, the graph, the panoramic environment, geometry and the conventions,
the metrics, the vocabulary, the models (the reasoning navigator, its seq2seq ablation, the matching
critic), rollouts, beam search and checkpoints. No module imports rclpy.
"""
