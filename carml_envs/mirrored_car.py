"""An oracle's input for ``CarmlNavDynamics-v0``: a car with a reversed steering linkage seen as the mirror
image of a normal one.

Why: steering is ``clip(a_1 * max_steer * g + o, +-max_steer)`` and the reward never sees the action, so a
car of gain g < 0 and offset o, driven by an action, moves as the mirror image (y -> arena_size - y) of a
car of gain ``|g|`` and offset -o driven by the same action in the mirrored layout. An oracle MLP told g must
otherwise learn steering = sign(g) x f(observation), a product its ReLU units learn slowly: the plain
oracle drives few reversed cars to the goal (docs/misc/hidden_tasks.md). Mirroring its observation of
every reversed car (beams reversed; y, heading, the goal's lateral offset and bearing, the steering offset
negated; the gain's magnitude kept) shows it only normal cars, which it learns once for both signs.

It changes the oracle's own input only: the family's tasks, reward and blind observation stay.
"""

from __future__ import annotations

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor

BEAMS = 129
# The observation of CarmlNavDynamics-v0 with observe_task (and normalize_obs, relative_goal):
# beams, then x, y, heading, the goal's (d cos b, d sin b, b), then offset, gain, speed gain.
Y, HEADING, GOAL_LATERAL, BEARING, OFFSET, GAIN = (BEAMS + i for i in (1, 2, 4, 5, 6, 7))
NEGATED = [Y, HEADING, GOAL_LATERAL, BEARING, OFFSET]
SIZE = BEAMS + 9


class MirroredCarFeatures(BaseFeaturesExtractor):
    """The observation as it is for a car of gain >= 0, mirrored for one of gain < 0 (module docstring)."""

    def __init__(self, observation_space: spaces.Space) -> None:
        if not isinstance(observation_space, spaces.Box) or observation_space.shape != (SIZE,):
            raise ValueError(
                f"MirroredCarFeatures reads CarmlNavDynamics-v0's observation with observe_task=True, "
                f"shape ({SIZE},); got {observation_space}"
            )
        low, high = observation_space.low, observation_space.high
        if not np.allclose(low[NEGATED], -high[NEGATED]):
            raise ValueError(
                "MirroredCarFeatures needs normalize_obs=True and relative_goal=True (the mirrored entries "
                "must be centred on 0)"
            )
        super().__init__(observation_space, SIZE)

    def forward(self, observations: th.Tensor) -> th.Tensor:
        mirrored = observations.clone()
        mirrored[:, :BEAMS] = observations[:, :BEAMS].flip(1)
        mirrored[:, NEGATED] = -observations[:, NEGATED]
        mirrored[:, GAIN] = observations[:, GAIN].abs()
        return th.where(observations[:, GAIN : GAIN + 1] < 0, mirrored, observations)
