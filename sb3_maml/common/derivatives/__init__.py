"""The derivatives a meta-algorithm takes (``interface``), in closed form for plain MLPs (``closed_form``) or
by autograd for any policy (``autograd``), and the choice between them, made once per policy here so that
neither engine imports the other."""

from __future__ import annotations

from sb3_maml.common.derivatives.autograd import AutogradDerivatives
from sb3_maml.common.derivatives.closed_form import MLPDerivatives
from sb3_maml.common.derivatives.interface import Curvature, Derivatives, Gradient
from sb3_maml.common.policies import MAMLPolicy

__all__ = ["AutogradDerivatives", "Curvature", "Derivatives", "Gradient", "MLPDerivatives", "derivatives_for"]


def derivatives_for(policy: MAMLPolicy, closed_form: bool | None = None) -> Derivatives:
    """The closed form where the policy allows it (``closed_form=None``), autograd (False), or the closed
    form required (True: ValueError for another policy)."""
    closed = None if closed_form is False else MLPDerivatives.for_policy(policy)
    if closed_form and closed is None:
        raise ValueError(
            "closed-form derivatives need an actor MLP of Linear and ReLU / Tanh / Identity layers, got a "
            f"{type(policy).__name__} with other modules"
        )
    return closed if closed is not None else AutogradDerivatives(policy)
