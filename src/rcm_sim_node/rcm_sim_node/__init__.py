"""R2R-format world, procedural houses, batched panoramic environment, official metrics and the simulator node."""
