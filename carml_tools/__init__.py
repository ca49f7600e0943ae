"""CarmlNav tooling around ``sb3_maml`` and ``carml_envs``: the held-out evaluation CLI (``evaluate``),
the figures (``figures``), the rl_zoo3 launcher and its glue (``zoo``) and ``make train``'s script
(``train``). The algorithm package ``sb3_maml`` knows no env; this package is where CarmlNav is known.
"""
