"""MAML-TRPO (Finn et al. 2017), with Meta-SGD's learned step sizes (Li et al. 2017) as an option."""

from sb3_maml.maml.maml import MAML

__all__ = ["MAML"]
