"""The dynamics oracle fed an estimated car (carml_tools.identify): a step's features against the bicycle
model's closed form, the history's order, what the oracle is fed, the shipped adaptation module's
estimates on held-out cars, save/load and bad input."""

from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np
import pytest
import torch as th

from carml_envs import CarmlNavVecEnv, NavConfig, NavTask
from carml_envs.tasks import VehicleDynamics
from carml_tools import evaluate, identify
from carml_tools.evaluate import held_out_tasks
from carml_tools.run_files import saved_env_kwargs

ROOT = Path(__file__).resolve().parents[1]
ORACLE = ROOT / "trained_agents/ppo/CarmlNavDynamics-v0_3/CarmlNavDynamics-v0.zip"
MODULE = ROOT / "trained_agents/rma/CarmlNavDynamics-v0_1/adaptation_module.pt"
KWARGS = {"random_dynamics": True, "observe_task": True, "normalize_obs": True, "relative_goal": True}


@pytest.mark.parametrize(
    ("car", "action", "heading"),
    [
        ((0.0, 1.0, 1.0), (1.0, 0.0), 2.5),
        ((0.1, -0.7, 0.6), (0.8, 0.5), 2.5),
        ((-0.12, 0.5, 0.9), (-0.4, -1.0), 2.5),
        ((0.0, 1.0, 1.0), (1.0, 1.0), 3.1),  # a left turn across +pi: the heading wraps to -pi
        ((0.05, 0.8, 0.7), (1.5, -2.0), -3.1),  # commands beyond [-1, 1], clipped as the env clips them
    ],
)
def test_step_features_are_the_bicycle_models_chord_and_turn(car, action, heading):
    venv = CarmlNavVecEnv(1, **KWARGS)
    cfg = venv.config
    start = (5.0, 5.0, heading)
    venv.env_method("reset_task", NavTask((), start, (9.0, 1.0, 0.0), dynamics=VehicleDynamics(*car)))
    obs = np.asarray(venv.reset())
    next_obs = np.asarray(venv.step(np.array([action]))[0])
    features = identify.step_features(cfg, obs, np.array([action]), next_obs)[0]
    offset, gain, speed_gain = car
    clipped = np.clip(action, -1.0, 1.0)
    speed = clipped[0] * cfg.max_speed * speed_gain
    steer = np.clip(clipped[1] * cfg.max_steer * gain + offset, -cfg.max_steer, cfg.max_steer)
    turn = speed * math.tan(steer) * cfg.dt / cfg.wheelbase
    chord = speed * cfg.dt * np.sinc(turn / 2 / np.pi)  # the arc's chord, at half the turn from the heading
    reach = cfg.max_speed * cfg.dt
    expected = [
        chord * math.cos(turn / 2) / reach,
        chord * math.sin(turn / 2) / reach,
        turn / (reach * math.tan(cfg.max_steer) / cfg.wheelbase),
        *clipped,
    ]
    np.testing.assert_allclose(features, expected, atol=2e-4)  # float32 observations


def test_history_keeps_the_latest_steps_first_and_forgets_a_new_episodes_rows():
    history = identify.History(2, 3)
    for k in range(4):
        history.push(np.full((2, identify.FEATURES), float(k)))
    np.testing.assert_array_equal(history.features[:, :, 0], [[3, 2, 1], [3, 2, 1]])
    history.reset(np.array([1]))
    history.push(np.full((2, identify.FEATURES), 9.0))
    np.testing.assert_array_equal(history.mask, [[1, 1, 1], [1, 0, 0]])
    inputs = history.inputs()
    assert inputs.shape == (2, 3 * (identify.FEATURES + 1))
    np.testing.assert_array_equal(inputs[1, : identify.FEATURES], 9.0)
    np.testing.assert_array_equal(inputs[1, identify.FEATURES : 3 * identify.FEATURES], 0.0)
    with pytest.raises(ValueError, match="history length"):
        identify.History(2, 0)


class Recorder:
    """A stand-in oracle: records what it is fed, drives straight ahead."""

    def __init__(self) -> None:
        self.fed: list[np.ndarray] = []

    def predict(self, obs: np.ndarray, deterministic: bool = True) -> tuple[np.ndarray, None]:
        self.fed.append(obs.copy())
        return np.tile([0.5, 0.2], (len(obs), 1)), None


def test_the_oracle_is_fed_the_estimate_in_place_of_the_car_and_the_rest_untouched():
    tasks = held_out_tasks(3, KWARGS, seed=0)
    seen: list[float] = []
    latest: list[np.ndarray] = []

    def estimator(history: identify.History) -> np.ndarray:
        seen.append(history.mask.sum(axis=1)[0])
        latest.append(history.features[:, 0].copy())
        return np.tile([0.05, -0.8, 0.7], (len(history.mask), 1))

    model = Recorder()
    predictor = identify.fed_predictor(model, NavConfig.from_kwargs(**KWARGS), estimator, history=2)
    episodes = evaluate.episodes_on_tasks(predictor, tasks, KWARGS)
    assert len(episodes) == 3
    np.testing.assert_array_equal(model.fed[0][:, -3:], np.tile([0.05, -0.8, 0.7], (3, 1)).astype(np.float32))
    assert seen[:4] == [0, 1, 2, 2]  # the steps seen so far, up to the history's length
    config = NavConfig.from_kwargs(**KWARGS)
    for t in (1, 2):  # the newest step is the one between the last two observations, with its action
        action = np.tile([0.5, 0.2], (3, 1))
        expected = identify.step_features(config, model.fed[t - 1], action, model.fed[t])
        np.testing.assert_allclose(latest[t], expected, atol=1e-12)
    venv = CarmlNavVecEnv(3, **KWARGS)
    venv.seed(0)
    for i, task in enumerate(tasks):
        venv.env_method("reset_task", task, indices=[i])
    first = np.asarray(venv.reset())
    np.testing.assert_array_equal(model.fed[0][:, :-3], first[:, :-3])  # only the car's entries change
    np.testing.assert_allclose(first[:, -3:], [t.dynamics.as_array() for t in tasks], rtol=1e-6)
    assert (identify.nominal_car(identify.History(2, 1)) == [[0, 1, 1], [0, 1, 1]]).all()


def test_the_shipped_module_tells_reversed_cars_and_loads_on_held_out_tasks():
    from stable_baselines3 import PPO

    module = identify.AdaptationModule.load(MODULE)
    oracle = PPO.load(ORACLE, device="cpu")
    kwargs = saved_env_kwargs(ORACLE)
    tasks = held_out_tasks(40, kwargs, seed=1)
    inputs, cars = identify.collect(oracle, kwargs, tasks, 24, module.history, module.estimate, seed=1)
    full = inputs[:, -1] == 1  # rows whose history is whole (the mask's oldest entry)
    with th.no_grad():
        estimate = module(th.as_tensor(inputs[full])).numpy()
    sign_right = np.mean(np.sign(estimate[:, 1]) == np.sign(cars[full, 1]))
    assert sign_right > 0.9, sign_right
    speed_error = np.abs(estimate[:, 2] - cars[full, 2]).mean()
    assert speed_error < 0.5 * np.abs(cars[full, 2] - cars[full, 2].mean()).mean()  # beats the mean


def test_save_load_round_trip_and_files_that_are_not_modules(tmp_path):
    module = identify.AdaptationModule(history=3, hidden=(8,))
    module.save(tmp_path / "m.pt")
    loaded = identify.AdaptationModule.load(tmp_path / "m.pt")
    history = identify.History(2, 3)
    history.push(np.arange(2 * identify.FEATURES, dtype=float).reshape(2, -1))
    np.testing.assert_array_equal(loaded.estimate(history), module.estimate(history))
    raw = (tmp_path / "m.pt").read_bytes()
    (tmp_path / "cut.pt").write_bytes(raw[: len(raw) // 2])
    th.save({"weights": th.zeros(2)}, tmp_path / "foreign.pt")
    (tmp_path / "text.pt").write_text("not a module")
    th.save(module, tmp_path / "pickled.pt")  # a whole pickled object: weights_only refuses it
    state = th.load(tmp_path / "m.pt", weights_only=True)
    state["state"] = {k: th.zeros(1) for k in state["state"]}
    th.save(state, tmp_path / "shapes.pt")
    for name in ("cut.pt", "foreign.pt", "missing.pt", "text.pt", "pickled.pt", "shapes.pt"):
        with pytest.raises(ValueError, match=name):
            identify.AdaptationModule.load(tmp_path / name)
    with pytest.raises(ValueError, match="history"):
        identify.AdaptationModule(history=0)
    empty = identify.History(2, 3)  # before any step: the nominal car, not the net's guess
    np.testing.assert_array_equal(module.estimate(empty), np.tile(identify.NOMINAL_CAR, (2, 1)))


def test_training_is_seeded_and_checks_its_budget():
    from stable_baselines3 import PPO

    oracle = PPO.load(ORACLE, device="cpu")
    kwargs = saved_env_kwargs(ORACLE)
    a, b = (
        identify.train_adaptation_module(oracle, kwargs, 4, 10, 3, 2, 2, seed=5, log=lambda _: None)
        for _ in range(2)
    )
    for key, value in a.state_dict().items():
        th.testing.assert_close(value, b.state_dict()[key], rtol=0, atol=0)
    with pytest.raises(ValueError, match="rounds"):
        identify.train_adaptation_module(oracle, kwargs, rounds=0)


def test_feed_car_rows_and_their_bad_input(tmp_path):
    rows = evaluate.main(
        [str(ORACLE), "--feed-car", "nominal", str(MODULE), "--n-tasks", "4", "--out", str(tmp_path / "fed")]
    )
    assert rows[0].model.endswith("fed the nominal car") and rows[0].n_tasks == 4
    assert "RMA" in rows[1].model and len(rows) == 2
    with pytest.raises(ValueError, match="observe_task"):
        identify.check_oracle_config(NavConfig.from_kwargs(random_dynamics=True, normalize_obs=True))
    maml = ROOT / "trained_agents/maml/CarmlNavDynamics-v0_2/CarmlNavDynamics-v0.zip"
    bad = [  # each refused before any model is scored (no table written)
        ([str(ORACLE), str(maml), "--feed-car", "nominal"], "plain oracle"),
        ([str(ORACLE), "--feed-car", "nominal", str(tmp_path / "missing.pt")], "missing.pt"),
        ([str(ORACLE), "--feed-car", "nominal", "--episodes-per-task", "3"], "--episodes-per-task"),
    ]
    for argv, match in bad:
        with pytest.raises(ValueError, match=match):
            evaluate.main([*argv, "--n-tasks", "2", "--out", str(tmp_path / "x")])
    assert not (tmp_path / "x.md").exists()


@pytest.mark.stored_data
def test_the_documented_fed_car_rows_regenerate(tmp_path, monkeypatch):
    """The first layouts of docs/evaluation_dynamics_fed_car's rows, outcome by outcome (deterministic)."""
    monkeypatch.chdir(ROOT)
    with (ROOT / "tests/data/evaluation_dynamics_fed_car_tasks.csv").open() as f:
        stored = list(csv.DictReader(f))
    oracle, module = (str(p.relative_to(ROOT)) for p in (ORACLE, MODULE))
    threads = th.get_num_threads()
    try:
        rows = evaluate.main(
            [oracle, "--feed-car", "nominal", module, "--n-tasks", "3", "--out", str(tmp_path / "e")]
        )
    finally:
        th.set_num_threads(threads)
    for row in rows:
        saved = [t for t in stored if t["model"] == row.model][:3]
        assert [r.task for r in row.per_task] == [int(t["task"]) for t in saved], row.model
        for record, t in zip(row.per_task, saved, strict=True):
            assert record.counts == {o: int(t[o]) for o in record.counts}, (row.model, record.task)
