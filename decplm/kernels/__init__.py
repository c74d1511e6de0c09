"""Pure Warp kernels over (world, robot, ...) arrays. No torch, no stateful classes."""
