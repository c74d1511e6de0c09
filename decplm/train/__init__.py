"""PyTorch trainers (PPO, MAPPO). Sees torch tensors only, through one env interface."""
