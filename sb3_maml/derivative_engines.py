"""Choosing the derivative engine once per policy: ``MLPDerivatives`` (closed form, ``sb3_maml.curvature``)
where the actor is a plain MLP, ``AutogradDerivatives`` (``sb3_maml.derivatives``) otherwise. Kept apart from
both, which it imports, so that neither imports the other's module."""

from __future__ import annotations

from sb3_maml.curvature import MLPDerivatives
from sb3_maml.derivatives import AutogradDerivatives, Derivatives
from sb3_maml.policies import MAMLPolicy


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
