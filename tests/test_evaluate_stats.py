"""The evaluation table's statistics against independent references, and its output formats."""

import csv
import math

import numpy as np
import pytest

from carml_tools.evaluate import (
    Episode,
    cluster_interval,
    markdown_table,
    mean_interval,
    parse_kwargs,
    summarize,
    wilson_interval,
    write_csv,
    write_task_csv,
)


def wilson_by_bisection(k: int, n: int, z: float = 1.959963984540054) -> tuple[float, float]:
    """The Wilson interval as its definition: the p whose score |k/n - p| / sqrt(p(1-p)/n) equals z."""

    def score(p: float) -> float:
        return abs(k / n - p) / math.sqrt(p * (1 - p) / n) - z

    def root(lo: float, hi: float) -> float:
        for _ in range(200):
            mid = 0.5 * (lo + hi)
            if (score(lo) > 0) == (score(mid) > 0):
                lo = mid
            else:
                hi = mid
        return 0.5 * (lo + hi)

    phat, eps = k / n, 1e-15
    low = 0.0 if k == 0 else root(eps, min(phat, 1 - eps))
    high = 1.0 if k == n else root(max(phat, eps), 1 - eps)
    return low, high


@pytest.mark.parametrize(
    ("k", "n"), [(0, 100), (1, 100), (37, 100), (50, 100), (99, 100), (100, 100), (3, 7)]
)
def test_wilson_interval_matches_its_definition(k, n):
    np.testing.assert_allclose(wilson_interval(k, n), wilson_by_bisection(k, n), atol=1e-9)
    assert (wilson_interval(k, n)[0] == 0.0) == (k == 0) and (wilson_interval(k, n)[1] == 1.0) == (k == n)


def test_wilson_interval_known_value():
    # 0 successes in 100 trials: the upper bound is z^2 / (n + z^2), the textbook "rule of 3.8".
    z = 1.959963984540054
    assert wilson_interval(0, 100)[1] == pytest.approx(z * z / (100 + z * z), rel=1e-12)


@pytest.mark.parametrize(("k", "n"), [(1, 0), (-1, 10), (11, 10)])
def test_wilson_interval_rejects_bad_counts(k, n):
    with pytest.raises(ValueError, match="n|successes"):
        wilson_interval(k, n)


def test_mean_interval_is_mean_plus_minus_z_standard_error():
    rng = np.random.default_rng(0)
    x = rng.normal(3.0, 2.0, size=200)
    mean, lo, hi = mean_interval(x)
    se = np.sqrt(np.sum((x - x.mean()) ** 2) / (x.size - 1)) / np.sqrt(x.size)
    assert mean == pytest.approx(x.mean())
    assert hi - mean == pytest.approx(1.959963984540054 * se)
    assert mean - lo == pytest.approx(hi - mean)
    with pytest.raises(ValueError, match="at least one"):
        mean_interval([])


def _episode(task: int, ret: float, outcome: str) -> Episode:
    return Episode(task=task, ret=ret, outcome=outcome, length=1, path=np.zeros((2, 2)))


def test_summarize_counts_outcomes_and_averages_returns_per_task():
    episodes = [
        _episode(0, 10.0, "success"),
        _episode(0, 20.0, "collision"),  # task 0's mean return is 15
        _episode(1, -5.0, "timeout"),
        _episode(2, 0.0, "collision"),
    ]
    row = summarize(episodes, "m.zip", "td3", "-")
    assert (row.n_tasks, row.n_episodes) == (3, 4)
    # Rates are means over tasks (task 0's two episodes count as one task).
    assert row.rates["success"][0] == 0.5 / 3
    assert row.rates["collision"][0] == 0.5
    assert row.rates["timeout"][0] == 1 / 3
    assert [t.counts for t in row.per_task] == [
        {"success": 1, "collision": 1, "timeout": 0},
        {"success": 0, "collision": 0, "timeout": 1},
        {"success": 0, "collision": 1, "timeout": 0},
    ]
    # Per-task collision rates 1/2, 0, 1: the cluster interval, not Wilson's over 4 independent episodes.
    assert row.rates["collision"] == pytest.approx(cluster_interval([0.5, 0.0, 1.0], 4))
    assert row.mean_return[0] == pytest.approx((15.0 - 5.0 + 0.0) / 3)
    with pytest.raises(ValueError, match="unknown outcomes"):
        summarize([_episode(0, 0.0, "crashed")], "m", "td3", "-")
    with pytest.raises(ValueError, match="at least one episode"):
        summarize([], "m", "td3", "-")


@pytest.mark.parametrize("k", [0, 1, 37, 100])
def test_cluster_interval_with_one_episode_per_task_is_wilsons(k):
    rates = [1.0] * k + [0.0] * (100 - k)
    p, low, high = cluster_interval(rates, 100)
    assert p == k / 100
    np.testing.assert_allclose((low, high), wilson_interval(k, 100), rtol=1e-12, atol=1e-15)


def _coverage(interval, n_tasks: int = 40, n_draws: int = 10, trials: int = 3000) -> float:
    """How often ``interval(task_rates, counts, n_episodes)`` covers the true mean success of a layout
    population whose per-layout success probabilities differ (Beta(2, 0.5): most layouts easy, some
    hard), each layout scored with ``n_draws`` Bernoulli draws."""
    rng = np.random.default_rng(0)
    true_mean = 2.0 / 2.5
    hits = 0
    for _ in range(trials):
        p = rng.beta(2.0, 0.5, size=n_tasks)
        successes = rng.binomial(n_draws, p)
        low, high = interval(successes / n_draws, successes, n_tasks * n_draws)
        hits += low <= true_mean <= high
    return hits / trials


def test_cluster_interval_covers_the_layout_mean_where_pooled_wilson_does_not():
    clustered = _coverage(lambda rates, _, n: cluster_interval(rates, n)[1:])
    pooled = _coverage(lambda _, successes, n: wilson_interval(int(successes.sum()), n))
    assert 0.93 <= clustered <= 0.97  # nominal 95 % (measured 94.3 %)
    assert pooled < 0.8  # episodes of one layout taken as independent: far too narrow (measured 69 %)


def test_cluster_interval_rejects_bad_input():
    with pytest.raises(ValueError, match="at least one task"):
        cluster_interval([], 3)
    with pytest.raises(ValueError, match="at least the number of tasks"):
        cluster_interval([0.5, 0.5], 1)
    assert cluster_interval([1.0, 1.0], 10) == (1.0, *wilson_interval(2, 2))  # all 100 %: tasks as the sample


def test_markdown_and_csv_hold_the_same_numbers(tmp_path):
    row = summarize([_episode(0, 1.0, "success"), _episode(1, 3.0, "timeout")], "a.zip", "maml", "1")
    table = markdown_table([row])
    lines = table.strip().splitlines()
    assert lines[0].startswith("| model | algo | adaptation steps |")
    assert lines[0].startswith("| model | algo | adaptation steps | tasks | draws | episodes |")
    assert "| a.zip | maml | 1 | 2 | 1 | 2 | 50.0 [" in lines[2]
    write_csv([row], tmp_path / "t.csv")
    with (tmp_path / "t.csv").open() as f:
        (record,) = list(csv.DictReader(f))
    assert float(record["success_rate"]) == 0.5
    assert float(record["mean_return"]) == 2.0
    assert float(record["success_ci_low"]) == pytest.approx(wilson_interval(1, 2)[0])
    assert int(record["n_draws"]) == 1
    write_task_csv([row], tmp_path / "tasks.csv")
    with (tmp_path / "tasks.csv").open() as f:
        tasks = list(csv.DictReader(f))
    assert [(t["task"], t["success"], t["timeout"], float(t["mean_return"])) for t in tasks] == [
        ("0", "1", "0", 1.0),
        ("1", "0", "1", 3.0),
    ]


def test_parse_kwargs_reads_literals_like_rl_zoo3():
    assert parse_kwargs(["reward:'r2'", "fixed_start:True", "goal_bonus:0", "name:r1"]) == {
        "reward": "r2",
        "fixed_start": True,
        "goal_bonus": 0,
        "name": "r1",
    }
    with pytest.raises(ValueError, match="key:value"):
        parse_kwargs(["reward"])


def test_episode_records_are_the_sampler_episodes_one_by_one_without_dropped_ones():
    from test_maml_processing import random_episodes

    from sb3_maml.common.evaluation import episode_records

    episodes = random_episodes(2, m=2, t=6, b=3, d=3)
    episodes.success = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    episodes.collision = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 0.0]])
    episodes.rewards[1, 0, 1] = np.nan
    assert episodes.drop_nonfinite() == 1
    records = episode_records(episodes, xy=slice(1, 3))
    assert [(r.task, r.outcome) for r in records] == [
        (0, "success"), (0, "collision"), (0, "timeout"), (1, "timeout"), (1, "success")
    ]  # fmt: skip
    kept = [(m, b) for m in range(2) for b in range(3) if (m, b) != (1, 1)]
    for record, (m, b) in zip(records, kept, strict=True):
        assert record.ret == pytest.approx(float(episodes.returns[m, b]))
        assert record.length == episodes.lengths[m, b] == len(record.path)
        np.testing.assert_array_equal(record.path, episodes.obs[m, : record.length, b, 1:3])
    assert all(r.path is None for r in episode_records(episodes))


def test_rows_split_by_the_sign_of_the_steering_gain():
    """The dynamics family's rows again on the normal and on the reversed cars: each part is summarized
    from its own tasks' records; a family without random dynamics has no split."""
    from types import SimpleNamespace

    from carml_tools.evaluate import TaskRecord, split_by_steering_gain, summarize_tasks

    outcomes = [("success", 1.0), ("collision", 2.0), ("success", 3.0), ("timeout", 4.0)]
    records = [
        TaskRecord(i, 1, {o: int(o == outcome) for o in ("success", "collision", "timeout")}, ret)
        for i, (outcome, ret) in enumerate(outcomes)
    ]
    row = summarize_tasks(records, "m.zip", "ppo", "-")
    cars = [SimpleNamespace(dynamics=SimpleNamespace(steer_gain=g)) for g in (0.8, -0.6, 1.0, -0.9)]
    split = split_by_steering_gain([row], cars)
    assert [label for label, _ in split] == ["gain > 0", "gain < 0"]
    normal, reversed_ = (r for _, r in split)
    assert [t.task for t in normal.per_task] == [0, 2] and [t.task for t in reversed_.per_task] == [1, 3]
    assert normal.rates["success"][0] == 1.0 and reversed_.rates["success"][0] == 0.0
    assert (normal.mean_return[0], reversed_.mean_return[0]) == (2.0, 3.0)
    nominal = [SimpleNamespace(dynamics=SimpleNamespace(steer_gain=1.0))] * 4
    assert split_by_steering_gain([row], nominal) == []
