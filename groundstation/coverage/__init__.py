"""The paper's coverage math, pure: domain, density, sensing models, the exact engine (H, ∇H)
and the neighbour search."""
