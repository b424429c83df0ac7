"""The procedural R2R-format world: layouts, features, instructions, and the generator."""
