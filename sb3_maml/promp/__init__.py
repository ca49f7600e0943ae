"""ProMP: Proximal Meta-Policy Search (Rothfuss et al. 2019)."""

from sb3_maml.promp.promp import ProMP

__all__ = ["ProMP"]
