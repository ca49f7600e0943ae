"""``curvature_dtype="auto"``: the KL-Hessian-vector products in bfloat16 where the device multiplies
bfloat16 natively, in the policy's dtype elsewhere.

bfloat16 products cut the conjugate gradient's cost where the hardware has bfloat16 matmul instructions
and multiply it where it has none (docs/misc/benchmarks.md): a fixed choice is right on one machine and a
trap on another. The rule reads the hardware's capability as torch reports it, not a timing: a capability
is the same on every run of a machine, so a seeded run stays reproducible there, while a micro-benchmark
under load could choose differently from one run to the next. bfloat16 is native on

- CPUs with AMX-BF16 or AVX-512 BF16 (``torch.cpu.get_capabilities()``; oneDNN's bfloat16 matmuls);
- CUDA GPUs of compute capability 8.0 and later (bfloat16 tensor cores).

Everything else keeps the policy's dtype: AVX2 or plain AVX-512 CPUs, Arm CPUs (their bfloat16 paths are
not measured here), older GPUs, MPS. A zip keeps the user's choice ("auto"), which the loading machine
resolves again.
"""

from __future__ import annotations

import functools

import torch as th

AUTO = "auto"
# The CPU features with bfloat16 matmul instructions that oneDNN uses (torch.cpu.get_capabilities() keys).
CPU_BF16_FEATURES = ("amx_bf16", "avx512_bf16")


def curvature_dtype_name(value: str | th.dtype | None) -> str | None:
    """The user's choice as saved: ``"auto"``, None or a floating dtype's name ("bfloat16"), a string so
    that it saves as one; ValueError for anything else."""
    if value is None or value == AUTO:
        return value
    candidate = getattr(th, value, None) if isinstance(value, str) and value else value
    if not isinstance(candidate, th.dtype) or not candidate.is_floating_point:
        raise ValueError(
            f"curvature_dtype must be 'auto', None or a floating torch dtype (or its name), got {value!r}"
        )
    return str(candidate).removeprefix("torch.")


def as_dtype(name: str | None) -> th.dtype | None:
    """The torch dtype of a resolved name (None stays None: the policy's dtype)."""
    return None if name is None else getattr(th, name)


@functools.cache
def cpu_has_native_bf16() -> bool:
    """Whether this CPU multiplies bfloat16 natively (AMX-BF16 or AVX-512 BF16); asked once per process."""
    capabilities = th.cpu.get_capabilities()
    return any(bool(capabilities.get(feature, False)) for feature in CPU_BF16_FEATURES)


def native_bf16(device: th.device) -> bool:
    """Whether ``device`` multiplies bfloat16 natively: the rule of this module's docstring."""
    if device.type == "cpu":
        return cpu_has_native_bf16()
    if device.type == "cuda":
        return th.cuda.get_device_capability(device)[0] >= 8
    return False


def resolve_curvature_dtype(choice: str | None, device: th.device, closed_form: bool) -> str | None:
    """The dtype name the meta-objective gets for the user's ``choice`` (None: the policy's dtype).

    ``"auto"`` gives bfloat16 where ``device`` multiplies it natively and the closed-form derivatives can
    run the products in it, else None; an explicit dtype needs the closed form (ValueError otherwise)."""
    if choice == AUTO:
        return "bfloat16" if closed_form and native_bf16(device) else None
    if choice is not None and not closed_form:
        raise ValueError(
            f"curvature_dtype={choice!r} needs the closed-form derivatives: an actor MLP of Linear and "
            "ReLU / Tanh / Identity layers"
        )
    return choice


def auto_choice_line(resolved: str | None, device: th.device, policy_dtype: th.dtype) -> str:
    """What a verbose model prints once, at setup: the dtype ``"auto"`` chose, on which device, and why."""
    if resolved is not None:
        why = "native bfloat16 matmuls"
    elif native_bf16(device):
        why = "the autograd derivatives run in the policy's dtype"
    else:
        why = "no native bfloat16 matmuls"
    name = resolved or str(policy_dtype).removeprefix("torch.")
    return f"curvature_dtype='auto': {name} on {device} ({why})"
