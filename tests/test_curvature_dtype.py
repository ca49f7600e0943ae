"""``curvature_dtype="auto"``: resolved from the device's bfloat16 capability, saved as the user's choice
and resolved again on load; explicit dtypes and None as before (``sb3_maml.maml.curvature_dtype``)."""

from __future__ import annotations

import inspect

import pytest
import torch as th

import sb3_maml.maml.curvature_dtype as curvature_dtype
import sb3_maml.maml.maml as maml_module
from meta_rl_envs.navigation import Navigation2DVecEnv
from sb3_maml import MAML
from sb3_maml.common.zip_checks import read_checkpoint_data

TINY = dict(meta_batch_size=2, fast_batch_size=2, policy_kwargs=dict(net_arch=dict(pi=[8, 8], vf=[])))


def tiny_model(**kwargs) -> MAML:
    return MAML("MlpPolicy", Navigation2DVecEnv(4), seed=0, **{**TINY, **kwargs})


def force_native_bf16(monkeypatch: pytest.MonkeyPatch, native: bool) -> None:
    """The CPU probe answers ``native`` (what an AMX or AVX-512 BF16 CPU, or an AVX2 one, would say)."""
    monkeypatch.setattr(curvature_dtype, "cpu_has_native_bf16", lambda: native)


def test_auto_is_the_default_and_resolves_on_this_machine():
    model = tiny_model()
    assert model.curvature_dtype == "auto"
    capabilities = th.cpu.get_capabilities()
    native = capabilities.get("amx_bf16", False) or capabilities.get("avx512_bf16", False)
    assert model.resolved_curvature_dtype == ("bfloat16" if native else None)


@pytest.mark.parametrize("native", [True, False])
def test_auto_follows_the_probe_and_the_meta_objective_gets_it(monkeypatch, native):
    force_native_bf16(monkeypatch, native)
    seen: list[th.dtype | None] = []
    real = maml_module.MetaObjective

    def spy(*args, **kwargs):
        seen.append(inspect.signature(real).bind(*args, **kwargs).arguments.get("curvature_dtype"))
        return real(*args, **kwargs)

    monkeypatch.setattr(maml_module, "MetaObjective", spy)
    model = tiny_model().learn(n_meta_iterations=1)
    assert model.resolved_curvature_dtype == ("bfloat16" if native else None)
    assert seen == [th.bfloat16 if native else None]


@pytest.mark.parametrize("native", [True, False])
def test_explicit_choices_ignore_the_probe(monkeypatch, native):
    force_native_bf16(monkeypatch, native)
    for choice, resolved in ((None, None), ("float32", "float32"), (th.bfloat16, "bfloat16")):
        assert tiny_model(curvature_dtype=choice).resolved_curvature_dtype == resolved


def test_auto_keeps_the_policy_dtype_on_the_autograd_engine(monkeypatch):
    force_native_bf16(monkeypatch, True)
    elu = dict(net_arch=dict(pi=[8, 8], vf=[]), activation_fn=th.nn.ELU)  # no closed form
    assert tiny_model(policy_kwargs=elu).resolved_curvature_dtype is None
    with pytest.raises(ValueError, match="closed-form derivatives"):
        tiny_model(policy_kwargs=elu, curvature_dtype="bfloat16")


def test_cpu_probe_reads_torchs_capabilities(monkeypatch):
    for capabilities, native in (
        ({"avx2": True, "avx512_f": True, "amx_bf16": False, "avx512_bf16": False}, False),
        ({"avx2": True, "amx_bf16": True}, True),
        ({"avx2": True, "avx512_bf16": True}, True),
        ({"architecture": "aarch64", "bf16": True}, False),
    ):
        monkeypatch.setattr(th.cpu, "get_capabilities", lambda c=capabilities: c)
        curvature_dtype.cpu_has_native_bf16.cache_clear()
        assert curvature_dtype.native_bf16(th.device("cpu")) is native
    curvature_dtype.cpu_has_native_bf16.cache_clear()  # the real answer for the tests after this one


@pytest.mark.parametrize(("capability", "native"), [((8, 0), True), ((9, 0), True), ((7, 5), False)])
def test_cuda_rule_is_compute_capability_8(monkeypatch, capability, native):
    monkeypatch.setattr(th.cuda, "get_device_capability", lambda device=None: capability)
    assert curvature_dtype.native_bf16(th.device("cuda", 0)) is native
    assert curvature_dtype.native_bf16(th.device("meta")) is False


def test_zip_keeps_auto_and_the_loading_machine_resolves_it(monkeypatch, tmp_path):
    force_native_bf16(monkeypatch, True)
    model = tiny_model()
    assert model.resolved_curvature_dtype == "bfloat16"
    model.save(tmp_path / "maml.zip")
    data = read_checkpoint_data(tmp_path / "maml.zip")
    assert data["curvature_dtype"] == "auto" and "resolved_curvature_dtype" not in data
    force_native_bf16(monkeypatch, False)  # another machine
    loaded = MAML.load(tmp_path / "maml.zip")
    assert (loaded.curvature_dtype, loaded.resolved_curvature_dtype) == ("auto", None)
    force_native_bf16(monkeypatch, True)
    assert MAML.load(tmp_path / "maml.zip").resolved_curvature_dtype == "bfloat16"
    overridden = MAML.load(tmp_path / "maml.zip", curvature_dtype="float32")
    assert (overridden.curvature_dtype, overridden.resolved_curvature_dtype) == ("float32", "float32")


@pytest.mark.parametrize("bad", ["bf16", "Auto", "int32", "no_such_dtype", "", 3, th.int64])
def test_bad_values_are_a_clear_value_error(bad, tmp_path):
    with pytest.raises(ValueError, match=r"curvature_dtype must be 'auto', None or a floating torch dtype"):
        tiny_model(curvature_dtype=bad)
    tiny_model().save(tmp_path / "maml.zip")
    with pytest.raises(ValueError, match=r"curvature_dtype must be 'auto'"):
        MAML.load(tmp_path / "maml.zip", curvature_dtype=bad)


@pytest.mark.parametrize(("native", "line"), [(True, "bfloat16 on cpu"), (False, "float32 on cpu")])
def test_verbose_model_says_once_per_learn_what_auto_chose(monkeypatch, capsys, native, line):
    force_native_bf16(monkeypatch, native)
    tiny_model(verbose=1).learn(n_meta_iterations=1)
    printed = [row for row in capsys.readouterr().out.splitlines() if "curvature_dtype=" in row]
    assert printed == [f"curvature_dtype='auto': {line} ({'' if native else 'no '}native bfloat16 matmuls)"]
    tiny_model(verbose=1)  # a model that does not learn (a loaded zip, say) prints nothing
    tiny_model(verbose=0, curvature_dtype="bfloat16").learn(n_meta_iterations=1)
    assert "curvature_dtype" not in capsys.readouterr().out
