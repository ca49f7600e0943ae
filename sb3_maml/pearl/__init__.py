from sb3_maml.pearl.adaptation import PosteriorPolicy
from sb3_maml.pearl.pearl import PEARL
from sb3_maml.pearl.policies import PEARLPolicy

__all__ = ["PEARL", "PEARLPolicy", "PosteriorPolicy"]
