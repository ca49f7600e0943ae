"""The meta-algorithms by name: the tables the zoo launcher (``carml_tools.zoo``), its ``-optimize``
samplers and the Makefile's data-parallel check read, so a new algorithm joins them by joining one."""

from __future__ import annotations

from stable_baselines3.common.base_class import BaseAlgorithm

from sb3_maml.common.meta_algorithm import MetaAlgorithm
from sb3_maml.maml import MAML
from sb3_maml.pearl import PEARL
from sb3_maml.promp import ProMP

# The gradient-based meta-algorithms: one inner loop, a meta-batch split over ranks under torchrun.
META_ALGORITHMS: dict[str, type[MetaAlgorithm]] = {"maml": MAML, "promp": ProMP}
# The off-policy, context-based ones: one process, per-task replay buffers (rl_zoo3 runs them too).
OFF_POLICY_META_ALGORITHMS: dict[str, type[BaseAlgorithm]] = {"pearl": PEARL}
