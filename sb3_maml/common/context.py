"""CAVIA's context (Zintgraf et al. 2019, "Fast Context Adaptation via Meta-Learning"): a vector joined to
the policy's input, the only parameters the inner loop adapts with ``adapted_params="context"``."""

from __future__ import annotations

import torch as th
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from torch import nn

# The context's name in the flat actor layout of ``MAMLPolicy``.
CONTEXT = "features_extractor.context"


class ContextFeatures(BaseFeaturesExtractor):
    """CAVIA's input: the wrapped extractor's features with a context vector appended, ``[features, phi]``.

    phi (``context``) is a parameter of the flat actor layout that the inner loop adapts from 0 for each
    task; the outer step never moves it (``MetaAlgorithm.meta_trained``), so the meta-policy's is 0."""

    def __init__(self, features: BaseFeaturesExtractor, context_size: int) -> None:
        super().__init__(features._observation_space, features.features_dim + context_size)
        self.features = features
        self.context = nn.Parameter(th.zeros(context_size))

    def forward(self, observations: th.Tensor) -> th.Tensor:
        x = self.features(observations)
        return th.cat([x, self.context.to(x.dtype).expand(*x.shape[:-1], -1)], dim=-1)
