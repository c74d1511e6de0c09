"""Newton scenes, buffers and launch order: the environments."""
