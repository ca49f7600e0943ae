"""RL² (Duan et al. 2016) as trials of one task for sb3-contrib's ``RecurrentPPO``: the algorithm is
sb3-contrib's, the trial is ours."""

from sb3_maml.rl2.trial_vec_env import TrialVecEnv
from sb3_maml.rl2.trial_wrapper import TrialWrapper

__all__ = ["TrialVecEnv", "TrialWrapper"]
