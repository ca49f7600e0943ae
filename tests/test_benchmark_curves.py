"""``carml_tools.benchmark_curves``: a run's curve read from its TensorBoard log, stored as CSV, joined from
the parts of a run split across sittings, and drawn beside the published numbers."""

from __future__ import annotations

import shutil

import numpy as np
import pytest
from stable_baselines3.common.logger import Logger, TensorBoardOutputFormat

from carml_tools import benchmark_curves as bc
from carml_tools.log_rows import LogRows
from meta_rl_envs.navigation import Navigation2DVecEnv
from sb3_maml import MAML


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    """A 3-meta-iteration MAML run's TensorBoard folder and the rows its logger dumped."""
    folder = tmp_path_factory.mktemp("bench") / "MAML_1"
    model = MAML("MlpPolicy", Navigation2DVecEnv(4), meta_batch_size=2, fast_batch_size=2, seed=0)
    rows = LogRows()
    model.set_logger(Logger(folder=str(folder), output_formats=[TensorBoardOutputFormat(str(folder)), rows]))
    model.learn(n_meta_iterations=3)
    return folder, rows.rows


def test_a_tensorboard_run_reads_as_one_row_per_meta_iteration(run):
    folder, rows = run
    curve = bc.read_part(folder)
    assert curve.shape == (3, 4)
    np.testing.assert_array_equal(curve[:, 0], [r["time/total_timesteps"] for r in rows])
    for column, tag in ((2, "meta/return_before"), (3, "meta/return_after")):
        np.testing.assert_allclose(curve[:, column], [r[tag] for r in rows], rtol=1e-6)  # float32 in TB
    # The clock starts when the part does: the first iteration's own time, then the stamps.
    first = sum(rows[0][t] for t in bc.FIRST_ITERATION_TAGS)
    assert curve[0, 1] == pytest.approx(first, rel=1e-5) and (np.diff(curve[:, 1]) > 0).all()


def test_export_round_trips_and_parts_join_with_their_clocks_continued(run, tmp_path):
    folder, _ = run
    curve = bc.read_part(folder)
    stored = bc.read_part(bc.export([folder], tmp_path / "all.csv"))
    np.testing.assert_allclose(stored, curve, rtol=1e-5, atol=1e-3)  # seconds kept to the millisecond
    # The same run in two sittings: iterations 1-2, then 3 on a machine whose clock starts again.
    first, second = tmp_path / "a.csv", tmp_path / "b.csv"
    for path, part in ((first, stored[:2]), (second, stored[2:] - [0.0, stored[1, 1], 0.0, 0.0])):
        lines = [",".join(bc.COLUMNS), *(",".join(map(repr, row)) for row in part.tolist())]
        path.write_text("\n".join(lines) + "\n")
    np.testing.assert_allclose(bc.join_parts([second, first]), stored)  # any order: by transitions
    np.testing.assert_allclose(bc.read_part(bc.export([first, second], tmp_path / "joined.csv")), stored)
    with pytest.raises(ValueError, match="overlaps one that ends at"):
        bc.join_parts([first, first])
    with pytest.raises(ValueError, match="no parts"):
        bc.join_parts([])
    # A sitting ends past its last checkpoint: its part is cut there, where the next one continues.
    cut = bc.read_part(bc.export([folder], tmp_path / "cut.csv", until=int(curve[1, 0])))
    np.testing.assert_allclose(cut, stored[:2])
    with pytest.raises(ValueError, match="no meta-iteration ends at or before 10 transitions"):
        bc.export([folder], tmp_path / "none.csv", until=10)


def test_a_folder_of_several_sittings_is_refused_and_each_sittings_event_file_is_a_part(run, tmp_path):
    # A run resumed on the same machine goes on in the same TensorBoard folder, in an event file of its own.
    folder, _ = run
    (events,) = folder.glob(f"{bc.EVENTS}*")
    resumed = tmp_path / "MAML_1"
    resumed.mkdir()
    stamp = int(events.name[len(bc.EVENTS) :].split(".")[0])
    for name in (events.name, events.name.replace(str(stamp), str(stamp + 3600), 1)):
        shutil.copy(events, resumed / name)
    with pytest.raises(ValueError, match="holds 2 sittings' event files"):
        bc.read_part(resumed)
    for sitting in resumed.iterdir():
        np.testing.assert_array_equal(bc.read_part(sitting), bc.read_part(folder))
    not_text = tmp_path / "part.csv"
    not_text.write_bytes(events.read_bytes())
    with pytest.raises(ValueError, match="not a benchmark curve CSV"):
        bc.read_part(not_text)


@pytest.mark.parametrize(
    "text, message",
    [
        ("transitions,seconds,success\n1,2,3\n", "header must be transitions, seconds, return_before"),
        ("transitions,seconds,return_before,return_after\n", "at least one row of 4 numbers"),
        ("transitions,seconds,return_before,return_after\n1,2,x,4\n", "rows must be numbers"),
        ("transitions,seconds,return_before,return_after\n8,1,0,0\n8,2,0,0\n", "counts do not increase"),
    ],
)
def test_malformed_curves_are_refused_by_name(tmp_path, text, message):
    path = tmp_path / "bad.csv"
    path.write_text(text)
    with pytest.raises(ValueError, match=message):
        bc.read_part(path)
    with pytest.raises(ValueError, match="neither a curve CSV nor a TensorBoard run folder or event file"):
        bc.read_part(tmp_path / "missing")
    (tmp_path / "empty").mkdir()
    with pytest.raises(ValueError, match="no meta/return_before"):
        bc.read_part(tmp_path / "empty")


def test_the_cli_exports_and_draws_with_the_published_numbers(run, tmp_path, capsys, monkeypatch):
    from matplotlib.axes import Axes

    bands: list[tuple[float, float, str]] = []
    draw = Axes.axhspan

    def recording_axhspan(self, ymin, ymax, *args, **kwargs):
        bands.append((ymin, ymax, kwargs.get("label", "")))
        return draw(self, ymin, ymax, *args, **kwargs)

    monkeypatch.setattr(Axes, "axhspan", recording_axhspan)
    folder, _ = run
    csv_path = bc.main(["export", str(folder), str(tmp_path / "part.csv")])
    png = bc.main(["plot", str(csv_path), "--env", "HalfCheetahVel-v0", "--out", str(tmp_path / "c.png")])
    assert png.is_file() and png.stat().st_size > 10_000
    assert "HalfCheetahVel-v0: 3 meta-iterations" in capsys.readouterr().out
    # Both panels carry the papers' numbers: the MAML paper's, and ANIL's MAML at mean +- 1 sd.
    assert bands.count((-139.0 - 18.9, -139.0 + 18.9, "ANIL Table 2: MAML after adaptation, ± 1 sd")) == 2
    assert sum(label.startswith("MAML paper Fig. 5") for *_, label in bands) == 4


def test_compare_draws_a_meta_algorithms_and_pearls_returns_and_refuses_a_success_curve(
    run, tmp_path, capsys
):
    folder, rows = run
    maml = bc.export([folder], tmp_path / "maml.csv")
    pearl = tmp_path / "pearl.csv"
    pearl.write_text("transitions,seconds,rollout/ep_rew_mean\n1000,10.0,-300.5\n2000,20.0,-250.25\n")
    kind, curve = bc.return_curve(maml)
    assert kind == "return after one inner step"
    np.testing.assert_allclose(curve[:, 2], [r["meta/return_after"] for r in rows], rtol=1e-6)
    assert bc.return_curve(pearl)[1].tolist() == [[1000, 10.0, -300.5], [2000, 20.0, -250.25]]
    out = bc.main(
        [
            "compare",
            f"MAML={maml}",
            f"PEARL={pearl}",
            "--env",
            "HalfCheetahVel-v0",
            "--out",
            str(tmp_path / "c.png"),
        ]
    )
    assert out.stat().st_size > 0
    printed = capsys.readouterr().out
    assert "PEARL: 2e+03 transitions, 0.01 h; last training episodes' return -250.2" in printed
    success = tmp_path / "success.csv"
    success.write_text("transitions,seconds,rollout/success_rate\n1000,10.0,0.5\n")
    with pytest.raises(ValueError, match="not a return"):
        bc.main(["compare", f"S={success}", "--env", "HalfCheetahVel-v0", "--out", str(tmp_path / "d.png")])
