"""``carml_tools.figures`` on real, short TensorBoard logs of TD3 and MAML trained on CarmlNav-v0."""

from __future__ import annotations

import numpy as np
import pytest
from matplotlib import image as mpimg
from PIL import Image
from stable_baselines3 import TD3

from carml_tools.figures import (
    GIF_PX,
    adaptation_episodes,
    export_curve,
    main,
    model_episodes,
    model_stem,
    plot_learning_curve,
    read_curve,
    read_scalars,
    run_name,
    running_mean,
)
from sb3_maml import MAML
from sb3_maml.common.callbacks import EpisodeReturnLogger

ENV_KWARGS = {"reward": "r2", "horizon": 30}


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """A TD3 and a MAML run, each writing TensorBoard logs and a zip, as the zoo layout names them."""
    root = tmp_path_factory.mktemp("fig")
    from stable_baselines3.common.env_util import make_vec_env

    env = make_vec_env("CarmlNav-v0", 1, seed=0, env_kwargs=ENV_KWARGS)
    td3 = TD3("MlpPolicy", env, learning_starts=60, batch_size=16, buffer_size=500, seed=0)
    td3.tensorboard_log = str(root / "runs" / "td3_exp2" / "CarmlNav-v0")
    logger = EpisodeReturnLogger()
    td3.learn(200, callback=logger, log_interval=1)
    td3.save(root / "td3.zip")

    import carml_envs

    maml_env = carml_envs.CarmlNavVecEnv(4, **ENV_KWARGS)
    maml = MAML("MlpPolicy", maml_env, meta_batch_size=2, fast_batch_size=2, seed=0)
    maml.tensorboard_log = str(root / "runs" / "maml_exp3" / "CarmlNav-v0")
    maml.learn(1, log_interval=1)  # one meta-iteration (a started one is finished) ...
    maml.learn(1, log_interval=1, reset_num_timesteps=False)  # ... and a second, same TensorBoard run
    maml.save(root / "maml.zip")
    return root, td3, logger, maml


def test_td3_episode_returns_in_tensorboard_are_monitors(runs):
    root, td3, logger, _ = runs
    (run,) = (root / "runs" / "td3_exp2" / "CarmlNav-v0").iterdir()
    scalars = read_scalars(run)
    episodes, returns = scalars["episode/return"]
    monitor_episodes = len(td3.get_env().env_method("get_episode_rewards")[0])  # Monitor's count
    assert logger.n_episodes == monitor_episodes >= 5
    np.testing.assert_array_equal(episodes, np.arange(1, logger.n_episodes + 1))
    monitor = [info["r"] for info in td3.ep_info_buffer]  # Monitor's own record of the same episodes
    np.testing.assert_allclose(returns[-len(monitor) :], monitor, rtol=1e-6)
    assert run_name(run, root / "runs") == "td3_exp2-TD3_1"


def test_figures_cli_writes_the_learning_curves_and_pictures(runs, tmp_path):
    root = runs[0]
    written = main(
        ["--runs", str(root / "runs"), "--out", str(tmp_path), "--model", str(root / "td3.zip")]
        + ["--model", str(root / "maml.zip"), "--n-layouts", "2", "--env-kwargs", "horizon:30", "reward:'r2'"]
    )
    names = sorted(p.name for p in written)
    assert names == sorted(
        [
            "maml_exp3-MAML_1.png",
            "td3_exp2-TD3_1.png",
            "td3-trajectories.png",
            "td3-episode.gif",
            "maml-trajectories.png",
            "maml-adaptation.png",
            "maml-episode.gif",
        ]
    )
    for path in written:
        assert path.stat().st_size > 1000
        if path.suffix == ".png":
            assert mpimg.imread(path).shape[2] in (3, 4)
    gif = Image.open(tmp_path / "td3-episode.gif")
    assert gif.size == (GIF_PX, GIF_PX) and gif.n_frames >= 2


def test_maml_curve_has_one_point_per_meta_iteration(runs):
    root, _, _, maml = runs
    (run,) = (root / "runs" / "maml_exp3" / "CarmlNav-v0").iterdir()
    scalars = read_scalars(run)
    assert scalars["meta/return_before"][1].size == scalars["meta/return_after"][1].size == 2
    assert scalars["meta/return_after"][0][-1] == maml.num_timesteps


def test_trajectories_start_at_the_task_start(runs):
    root = runs[0]
    for zip_name in ("td3.zip", "maml.zip"):
        tasks, episodes = model_episodes(root / zip_name, 3, seed=1, env_kwargs=ENV_KWARGS)
        for task, episode in zip(tasks, episodes, strict=True):
            np.testing.assert_allclose(episode.path[0], task.start[:2], atol=1e-5)
            assert len(episode.path) == episode.length + 1 <= ENV_KWARGS["horizon"] + 1


def test_the_adaptation_picture_draws_the_searched_episodes_from_the_start_and_the_adapted_one(runs):
    root = runs[0]
    tasks, searched, after = adaptation_episodes(root / "maml.zip", 2, seed=1, env_kwargs=ENV_KWARGS)
    assert len(tasks) == len(searched) == len(after) == 2
    for task, paths, episode in zip(tasks, searched, after, strict=True):
        assert len(paths) == 2  # the model's fast_batch_size episodes, each from the task's start
        for path in paths:
            assert 1 <= len(path) <= ENV_KWARGS["horizon"]
            np.testing.assert_allclose(path[0], task.start[:2], atol=1e-4)
        np.testing.assert_allclose(episode.path[0], task.start[:2], atol=1e-5)
    with pytest.raises(ValueError, match="MAML zip"):
        adaptation_episodes(root / "td3.zip", 1, env_kwargs=ENV_KWARGS)


def test_running_mean_matches_a_plain_loop():
    x = np.random.default_rng(0).normal(size=250)
    expected = [x[max(0, i - 99) : i + 1].mean() for i in range(len(x))]
    np.testing.assert_allclose(running_mean(x, 100), expected)
    with pytest.raises(ValueError, match="window"):
        running_mean(x, 0)


def test_learning_curve_needs_return_scalars(tmp_path):
    with pytest.raises(ValueError, match="no return scalars"):
        plot_learning_curve({"train/kl": (np.arange(3), np.ones(3))}, "x", tmp_path / "x.png")


def test_normalized_paths_are_drawn_in_world_metres():
    """With normalize_obs the observed path is in [-1, 1]; the picture must show it in the arena."""
    import gymnasium as gym
    import matplotlib.pyplot as plt

    from carml_tools.evaluate import Episode
    from carml_tools.figures import draw_episode

    env = gym.make("CarmlNav-v0", normalize_obs=True)
    obs, _ = env.reset(seed=3)
    task = env.unwrapped.get_task()
    observed = [obs[129:131]]
    for _ in range(5):
        obs, *_ = env.step(np.array([1.0, 0.3], dtype=np.float32))
        observed.append(obs[129:131])
    episode = Episode(0, 0.0, "timeout", 5, np.array(observed, dtype=np.float64))
    fig, ax = plt.subplots()
    draw_episode(ax, task, episode, 10.0, 0.3, normalized=True)
    (line,) = ax.lines[:1]
    np.testing.assert_allclose(line.get_xydata()[0], task.start[:2], atol=1e-5)
    plt.close(fig)


def test_comparison_figure_plots_success_against_transitions_and_wall_time(runs, tmp_path, capsys):
    root = runs[0]
    (td3_run,) = (root / "runs" / "td3_exp2" / "CarmlNav-v0").iterdir()
    (maml_run,) = (root / "runs" / "maml_exp3" / "CarmlNav-v0").iterdir()
    wall: dict = {}
    scalars = read_scalars(maml_run, wall)
    steps, seconds = wall["meta/success_after"]
    np.testing.assert_array_equal(steps, scalars["meta/success_after"][0])
    assert seconds.min() >= 0 and np.all(np.diff(seconds) >= 0)
    (written,) = main(["--out", str(tmp_path), "--compare", f"TD3={td3_run}", f"MAML={maml_run}"])
    assert written == tmp_path / "comparison.png" and mpimg.imread(written).shape[1] == 1100
    printed = capsys.readouterr().out
    end = running_mean(scalars["meta/success_after"][1], 1)[-1]  # 2 points: a window of 1
    assert f"MAML: {steps[-1]:.3g} transitions" in printed and f"end {end:.2f}" in printed
    with pytest.raises(ValueError, match="LABEL=RUN"):
        main(["--out", str(tmp_path), "--compare", str(td3_run)])


def test_an_exported_curve_draws_as_its_tensorboard_run(runs, tmp_path, capsys):
    """make ship's curve.csv holds the run's success per iteration with its transitions and seconds, and
    --compare draws and summarises it as it does the TensorBoard folder it came from."""
    (maml_run,) = (runs[0] / "runs" / "maml_exp3" / "CarmlNav-v0").iterdir()
    wall: dict = {}
    steps, values = read_scalars(maml_run, wall)["meta/success_after"]
    (written,) = main(["--out", str(tmp_path), "--export-curve", str(maml_run), str(tmp_path / "c.csv")])
    tag, csv_steps, csv_seconds, csv_values = read_curve(written)
    assert tag == "meta/success_after" and csv_steps.size == 2
    np.testing.assert_array_equal(csv_steps, steps)
    np.testing.assert_allclose(csv_seconds, wall["meta/success_after"][1], atol=5e-4)
    np.testing.assert_allclose(csv_values, values, rtol=1e-5)
    capsys.readouterr()
    main(["--out", str(tmp_path), "--compare", f"MAML={maml_run}", f"shipped={written}"])
    from_tb, from_csv = capsys.readouterr().out.splitlines()[:2]
    assert from_tb.removeprefix("MAML") == from_csv.removeprefix("shipped")


def test_a_curve_csv_of_another_shape_is_refused(tmp_path):
    bad = tmp_path / "bad.csv"
    bad.write_text("step,value\n1,0.5\n")
    with pytest.raises(ValueError, match="not a curve CSV"):
        read_curve(bad)
    header = "transitions,seconds,meta/success_after\n"
    for body, match in (
        ("", "at least one row"),
        ("10,0.5\n", "at least one row"),
        ("10,x,0.5\n", "numbers"),
    ):
        bad.write_text(header + body)
        with pytest.raises(ValueError, match=match):
            read_curve(bad)
    (tmp_path / "no_events").mkdir()
    with pytest.raises(ValueError, match="no meta/success_after or rollout/success_rate scalars"):
        export_curve(tmp_path / "no_events", tmp_path / "none.csv")
    assert not (tmp_path / "none.csv").exists()


def test_model_stems_name_the_experiment_or_the_shipped_algorithm():
    assert model_stem("logs/maml_exp1/maml/CarmlNav-v0_2/CarmlNav-v0.zip") == "maml_exp1-CarmlNav-v0_2"
    assert model_stem("trained_agents/ppo/CarmlNav-v0_1/CarmlNav-v0.zip") == "ppo-CarmlNav-v0_1"
    assert model_stem("somewhere/agent.zip") == "agent"
    family = "trained_agents/maml/CarmlNavHiddenGoal-v0_1/CarmlNavHiddenGoal-v0.zip"
    assert model_stem(family) == "maml-CarmlNavHiddenGoal-v0_1"


def test_a_run_without_success_scalars_exports_its_training_return(tmp_path):
    """PEARL on a standard benchmark logs no success: its shipped curve is the training episodes' return."""
    from stable_baselines3.common.logger import configure

    run = tmp_path / "PEARL_1"
    logger = configure(str(run), ["tensorboard"])
    for step, value in ((100, -300.0), (200, -250.0)):
        logger.record("rollout/ep_rew_mean", value)
        logger.dump(step=step)
    logger.close()
    with pytest.raises(ValueError, match="no meta/success_after or rollout/success_rate scalars"):
        main(["--out", str(tmp_path), "--export-curve", str(run), str(tmp_path / "c.csv")])  # not silently
    export = ["--export-curve", str(run), str(tmp_path / "c.csv"), "--curve-tag", "rollout/ep_rew_mean"]
    (written,) = main(["--out", str(tmp_path), *export])
    tag, steps, _, values = read_curve(written)
    assert tag == "rollout/ep_rew_mean"
    with pytest.raises(ValueError, match="a curve of rollout/ep_rew_mean"):  # not drawn as a success rate
        main(["--out", str(tmp_path), "--compare", f"PEARL={written}"])
    np.testing.assert_array_equal(steps, [100, 200])
    np.testing.assert_array_equal(values, [-300.0, -250.0])
