"""The shipped agents' documented results regenerate: ``carml_tools.evaluate`` on the first held-out layouts
gives ``tests/data/evaluation_tasks.csv``'s per-layout outcomes for every row that involves no sampling (TD3,
PPO, RL², the MAML meta-policies), and after adaptation per-layout rates consistent with the documented ones
(the adapted policies depend on sampled episodes, so only intervals can be checked: the first layouts' Wilson
interval over this run's draws against the same layouts' documented draws, since their rate need not be the
whole row's). An agent whose deterministic closed loop is chaotic in the float rounding
(``ROUNDING_CHAOTIC``, measured) is compared by intervals in every row, since on another CPU its layouts'
outcomes are another draw."""

from __future__ import annotations

import csv
from pathlib import Path

import pytest
import torch as th

from carml_tools.evaluate import cluster_interval, main, wilson_interval

pytestmark = pytest.mark.slow  # subprocesses, rl_zoo3 runs or stored-data reruns

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"
DATA = ROOT / "tests" / "data"
# Each env's shipped agents and the documented tables their rows are in (docs/<table>.csv; the per-task
# outcomes in tests/data/<table>_tasks.csv): a family's later agents in a table of their own, scored by the
# same command on the same held-out tasks.
TABLES = {
    "CarmlNav-v0": ("evaluation",),
    # The family's table on 200 held-out tasks first: a model's rows are regenerated from the first it is in.
    "CarmlNavHiddenGoal-v0": (
        "evaluation_hidden_goal_200",
        "evaluation_hidden_goal",
        "evaluation_hidden_goal_adapted",
        "evaluation_hidden_goal_pearl",
        "evaluation_hidden_goal_pearl_oracle",
        "evaluation_hidden_goal_pearl_scale1",
        "evaluation_hidden_goal_pearl_oracle_scale1",
        "evaluation_hidden_goal_pearl_pose_scale1",
        "evaluation_hidden_goal_pearl_scale1_kl",
        "evaluation_hidden_goal_pearl_decoder",
        "evaluation_hidden_goal_pearl_pose_decoder",
        "evaluation_hidden_goal_pearl_pose_decoder10",
    ),
    "CarmlNavDynamics-v0": ("evaluation_dynamics_200", "evaluation_dynamics", "evaluation_dynamics_adapted"),
}


def shipped(env_id: str) -> list[str]:
    return sorted(
        str(p.relative_to(ROOT)) for p in (ROOT / "trained_agents").glob(f"*/{env_id}_*/{env_id}.zip")
    )


def _read(path: Path) -> list[dict[str, str]]:
    with path.open() as f:
        return list(csv.DictReader(f))


def table_of(model: str, env_id: str) -> str:
    """The documented table that holds ``model``'s rows (the first, for a model in none: the test fails)."""
    for table in TABLES[env_id]:
        if (DOCS / f"{table}.csv").exists() and model in {r["model"] for r in _read(DOCS / f"{table}.csv")}:
            return table
    return TABLES[env_id][0]


SHIPPED = [(model, table_of(model, env_id)) for env_id in TABLES for model in shipped(env_id)]
N_TASKS = 3  # the first layouts of the documented 100 (sample_tasks draws them first)
# Returns are sums of up to 300 rewards along a closed-loop path whose actions round differently on other
# CPUs and other batch sizes (float_tolerance.py), and the loop amplifies that: on the machine that wrote the
# docs, TD3 on a batch of 3 layouts instead of 100 moved layout 0's return by 0.17 % (264.29 for 264.73;
# every other layout and agent by < 1e-7 relative), with the same outcome. 1 % bounds that.
RETURN_RTOL = 1e-2
# A return near 0 (a timeout that neither gains nor loses much) moves by as much in absolute terms, which is
# many per cent of it: ANIL on the hidden goal (promp/CarmlNavHiddenGoal-v0_3), layout 0's 11.84, read 11.63
# on MKL_CBWR=COMPATIBLE with the same outcome (5 of its 100 returns moved by > 1 %, no outcome changed:
# investigations/rounding_stability.py). Half a reward unit bounds that.
RETURN_ATOL = 0.5
# Agents whose deterministic closed loop is chaotic in the float rounding, so that even their unadapted row
# is one draw over rounding paths, compared like an adapted row (intervals) and not layout by layout.
# Measured on the 100 documented layouts between MKL's default path and MKL_CBWR=COMPATIBLE (AMD EPYC):
ROUNDING_CHAOTIC = {
    # 2 of 100 outcomes changed (success 9.0 -> 8.0 %) and 59 returns moved by more than 1 %, where every
    # other shipped agent measured changed at most 2 outcomes and moved at most 9 returns
    # (python investigations/rounding_stability.py trained_agents/*/*/*.zip).
    "trained_agents/pretrained/CarmlNavHiddenGoal-v0_1/CarmlNavHiddenGoal-v0.zip",
}


def _overlap(a: tuple[float, float], b: tuple[float, float]) -> bool:
    return a[0] <= b[1] and b[0] <= a[1]


@pytest.mark.parametrize(
    ("env_id", "table"), [(env, table) for env, tables in TABLES.items() for table in tables]
)
def test_every_shipped_agent_has_documented_rows(env_id, table):
    assert len(shipped("CarmlNav-v0")) == 5 and shipped(env_id)
    documented = {r["model"] for t in TABLES[env_id] for r in _read(DOCS / f"{t}.csv")}
    assert documented == set(shipped(env_id))
    tasks = _read(DATA / f"{table}_tasks.csv")
    for row in _read(DOCS / f"{table}.csv"):  # the per-layout file holds every row's layouts
        mine = [
            t for t in tasks if (t["model"], t["adaptation_steps"]) == (row["model"], row["adaptation_steps"])
        ]
        assert len(mine) == int(row["n_tasks"]) in (100, 200)
        assert sum(int(t["n_episodes"]) for t in mine) == int(row["n_episodes"])
        success = [int(t["success"]) / int(t["n_episodes"]) for t in mine]
        assert cluster_interval(success, int(row["n_episodes"])) == pytest.approx(
            tuple(float(row[f"success_{k}"]) for k in ("rate", "ci_low", "ci_high"))
        )


def test_rounding_chaotic_agents_are_shipped():
    assert {model for model, _ in SHIPPED} >= ROUNDING_CHAOTIC


@pytest.mark.stored_data
@pytest.mark.parametrize(("model", "table"), SHIPPED)
def test_a_shipped_agents_documented_rows_regenerate(model, table, tmp_path, monkeypatch):
    monkeypatch.chdir(ROOT)
    documented = {r["adaptation_steps"]: r for r in _read(DOCS / f"{table}.csv") if r["model"] == model}
    per_task = [t for t in _read(DATA / f"{table}_tasks.csv") if t["model"] == model]
    steps = sorted(k for k in documented if k.isdigit())  # MAML's documented adaptation steps
    threads = th.get_num_threads()
    try:
        rows = main(
            [model, "--n-tasks", str(N_TASKS), "--adaptation-draws", "2", "--out", str(tmp_path / "e")]
            + (["--num-steps", *steps] if steps else [])
        )
    finally:
        th.set_num_threads(threads)
    assert sorted(r.adaptation_steps for r in rows) == sorted(documented)
    for row in rows:
        if row.n_draws == 1 and model not in ROUNDING_CHAOTIC:  # the documented layouts' outcomes, exactly
            stored = [t for t in per_task if t["adaptation_steps"] == row.adaptation_steps][:N_TASKS]
            for record, saved in zip(row.per_task, stored, strict=True):
                assert record.task == int(saved["task"])
                assert record.counts == {o: int(saved[o]) for o in record.counts}, (model, record.task)
                assert record.mean_return == pytest.approx(
                    float(saved["mean_return"]), rel=RETURN_RTOL, abs=RETURN_ATOL
                )
        else:  # adapted on sampled episodes, or chaotic: the layouts' rate consistent with the documented one
            stored = [t for t in per_task if t["adaptation_steps"] == row.adaptation_steps][:N_TASKS]
            assert [r.task for r in row.per_task] == [int(t["task"]) for t in stored]
            for outcome in ("success", "collision"):
                now = wilson_interval(sum(r.counts[outcome] for r in row.per_task), row.n_episodes)
                then_n = sum(int(t["n_episodes"]) for t in stored)
                then = wilson_interval(sum(int(t[outcome]) for t in stored), then_n)
                assert _overlap(now, then), (model, row.adaptation_steps, outcome, now, then)
