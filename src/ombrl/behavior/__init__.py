"""Behavior policies and the datasets they make: online SAC training, picking and shipping the D4RL levels,
rolling policies out into datasets, and the named datasets (`hopper-medium`, ...) built from them."""
