"""Meta-reinforcement learning for Stable-Baselines3: second-order MAML-TRPO, ProMP, RL² trials."""

from sb3_maml.adaptation import AdaptedPolicy
from sb3_maml.evaluation import evaluate_adaptation
from sb3_maml.maml import MAML
from sb3_maml.policies import MAMLPolicy
from sb3_maml.promp import ProMP
from sb3_maml.trial_vec_env import TrialVecEnv
from sb3_maml.trials import TrialWrapper

__all__ = [
    "MAML",
    "AdaptedPolicy",
    "MAMLPolicy",
    "ProMP",
    "TrialVecEnv",
    "TrialWrapper",
    "evaluate_adaptation",
]
