"""Meta-reinforcement learning for Stable-Baselines3: MAML-TRPO (with Meta-SGD, ANIL's head, CAVIA's context),
ProMP, RL² trials and PEARL, each adapting where the task is hidden."""

from sb3_maml.common.adaptation import AdaptedPolicy
from sb3_maml.common.callbacks import EpisodeReturnLogger, MetaCheckpointCallback, StopAfterMetaIterations
from sb3_maml.common.evaluation import evaluate_adaptation
from sb3_maml.common.meta_algorithm import MetaAlgorithm
from sb3_maml.common.policies import MAMLPolicy
from sb3_maml.maml import MAML
from sb3_maml.pearl import PEARL, PEARLPolicy, PosteriorPolicy
from sb3_maml.promp import ProMP
from sb3_maml.registry import META_ALGORITHMS, OFF_POLICY_META_ALGORITHMS
from sb3_maml.rl2 import TrialVecEnv, TrialWrapper

__version__ = "0.5.0"

__all__ = [
    "MAML",
    "META_ALGORITHMS",
    "OFF_POLICY_META_ALGORITHMS",
    "PEARL",
    "PEARLPolicy",
    "PosteriorPolicy",
    "AdaptedPolicy",
    "EpisodeReturnLogger",
    "MAMLPolicy",
    "MetaAlgorithm",
    "MetaCheckpointCallback",
    "ProMP",
    "StopAfterMetaIterations",
    "TrialVecEnv",
    "TrialWrapper",
    "__version__",
    "evaluate_adaptation",
]
