"""The meta-algorithms by name: the one table the zoo launcher (``carml_tools.zoo``), its ``-optimize``
samplers and the Makefile's data-parallel check read, so a new algorithm joins them by joining it."""

from __future__ import annotations

from sb3_maml.common.meta_algorithm import MetaAlgorithm
from sb3_maml.maml import MAML
from sb3_maml.promp import ProMP

META_ALGORITHMS: dict[str, type[MetaAlgorithm]] = {"maml": MAML, "promp": ProMP}
