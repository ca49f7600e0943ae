"""The import path under which zips saved by sb3_maml 0.4 and earlier pickle their policy class
(``sb3_maml.policies.MAMLPolicy``); kept so that those zips, the shipped agents among them, load. New code
imports ``sb3_maml.MAMLPolicy`` (it lives in ``sb3_maml.common.policies``)."""

from sb3_maml.common.policies import MAMLPolicy

__all__ = ["MAMLPolicy"]
