"""Every results figure a page quotes is one that a generated table holds.

Results live in the tables the tools write: `docs/evaluation*.md` (`python -m carml_tools.evaluate`) and
`docs/reference_*.txt` (`benchmarks/meta_rl_reference.py`); pages include them or quote them. A results
figure is quoted in this project as a value with its 95 % interval, "66.8 [58.5, 74.2]" or "92 % [85, 96]"
(rounded to fewer digits is fine), or as a bare interval "[4.8, 16.2]". This test finds every such figure in
README.md and docs/**/*.md and fails when no generated table holds it at the precision it is written: a
figure typed by hand that drifted from its table, or one left behind when its table was regenerated.

Figures measured on runs that no generated table covers (levers tried and not shipped, earlier releases'
short runs) are listed in `NOT_GENERATED` with the reason; an entry that no page quotes any more fails too,
so the list cannot outlive its figures.

Limits: a bare "42 %" or a lone return is not checked (the pages use such numbers for much else: budgets,
step sizes, speed-ups), and a hand-typed figure can pass by coinciding with another row's (three numbers
must agree, at the written precision).
"""

from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"

_NUM = r"[-−]?\d+(?:\.\d+)?"
# A value, an optional percent sign, then its interval; a line break may fall anywhere a space is.
TRIPLE = re.compile(rf"(?<![\w.\-−])({_NUM})(?:\s?%)?\s+\[\s*({_NUM}),\s+({_NUM})\]")
# An interval on its own (not a Markdown link's text, a region such as [-0.5, 0.5]², or U[0, 2]).
PAIR = re.compile(rf"(?<![\w\]])\[\s*({_NUM}),\s+({_NUM})\](?![²(])")

# Figures no generated table holds, by page: the figure as written (whitespace collapsed) and why.
NOT_GENERATED: dict[str, dict[str, str]] = {
    "docs/misc/results.md": {
        "[18.9, 22.5]": "the previous release's sampled interval, quoted to explain the wider one now",
        "66 % [56, 75]": "multi-task TRPO with the per-task linear baseline: a lever run, not shipped",
        "49 % [41, 57]": "benchmarks/cross_adaptation.py on maml.yml (adapted on another layout)",
        "86 % [80, 90]": "benchmarks/cross_adaptation.py on maml_warm.yml (adapted on another layout)",
        "92.8 % [86.0, 96.4]": "the pretrained agent at fast_lr 0.002 on 50 layouts: a step-size probe",
        "57 % [47, 66]": "Meta-SGD from scratch: a lever run, not shipped",
    },
    "docs/misc/hidden_tasks.md": {
        "8.6 [5.1, 14.2]": "fixed-start variant of the hidden goal: a lever run, not shipped",
        "9.2 [6.2, 13.3]": "fixed-start variant of the hidden goal: a lever run, not shipped",
        "12.0 [7.0, 19.8]": "fixed start and 1 m goal variant: a lever run, not shipped",
        "97.0 [91.5, 99.0]": "fixed start and 1 m goal variant: a lever run, not shipped",
        "30.0 [21.9, 39.6]": "fixed start and 1 m goal variant: a lever run, not shipped",
        "32.8 [25.6, 40.9]": "fixed start and 1 m goal variant: a lever run, not shipped",
        "39.6 [32.9, 46.7]": "fixed start and 1 m goal variant: a lever run, not shipped",
        "8.6 [4.8, 15.1]": "MAML at 500 meta-iterations on the hidden goal: a lever run, not shipped",
        "2.8 [1.1, 6.8]": "Meta-SGD on the dynamics family (maml_dynamics_metasgd.yml): not shipped",
        "8.8 [5.1, 14.8]": "two inner steps in training (maml_dynamics_2step.yml): not shipped",
        "9.0 [5.4, 14.7]": "its one-step control: not shipped",
    },
    "docs/guide/reproducing.md": {
        "[7, 20]": "the paper's experiments at short budgets: earlier ten-minute runs, no generated table",
        "[4.2, 6.1]": "the paper's experiments at short budgets: earlier ten-minute runs, no generated table",
        "[7.0, 9.4]": "the paper's experiments at short budgets: earlier ten-minute runs, no generated table",
    },
}


def _float(text: str) -> float:
    return float(text.replace("−", "-"))


def _decimals(text: str) -> int:
    return len(text.split(".")[1]) if "." in text else 0


def _normal(text: str) -> str:
    return re.sub(r"\s+", " ", text.replace("−", "-"))


def generated_figures() -> set[tuple[float, float, float]]:
    """(value, low, high) of every figure with an interval in the generated tables and reference outputs."""
    sources = sorted(DOCS.glob("evaluation*.md")) + sorted(DOCS.glob("reference_*.txt"))
    return {
        (_float(a), _float(b), _float(c))
        for path in sources
        for a, b, c in TRIPLE.findall(path.read_text(encoding="utf-8"))
    }


def pages() -> list[Path]:
    return [ROOT / "README.md"] + sorted(p for p in DOCS.rglob("*.md") if not p.name.startswith("evaluation"))


def quoted_figures(text: str) -> list[tuple[str, tuple[str, ...]]]:
    """Every (figure as written, its numbers) in a page: values with intervals, then bare intervals."""
    found, spans = [], []
    for m in TRIPLE.finditer(text):
        found.append((m.group(0), m.groups()))
        spans.append(m.span())
    for m in PAIR.finditer(text):
        if not any(a <= m.start() and m.end() <= b for a, b in spans):
            found.append((m.group(0), m.groups()))
    return found


def held(numbers: tuple[str, ...], figures: set[tuple[float, float, float]]) -> bool:
    """Whether a generated figure rounds to these numbers at the precision each is written with."""
    values = [_float(x) for x in numbers]
    tolerances = [0.5 * 10 ** -_decimals(x) + 1e-9 for x in numbers]
    for figure in figures:
        parts = figure if len(numbers) == 3 else figure[1:]
        if all(abs(v - g) <= t for v, g, t in zip(values, parts, tolerances, strict=True)):
            return True
    return False


def test_the_generated_tables_are_read():
    figures = generated_figures()
    # 6 evaluation tables of 8-15 rows with 4 intervals each, and the reference outputs' rows.
    assert len(figures) > 200
    assert (66.8, 58.5, 74.2) in figures  # maml.yml after one step, docs/evaluation.md
    assert (
        230.85,
        182.01,
        279.68,
    ) in figures  # HalfCheetahDir after one step, docs/reference_halfcheetah_dir_500.txt


def test_the_matcher_rounds_but_does_not_drift():
    figures = generated_figures()
    assert held(("66.8", "58.5", "74.2"), figures)
    assert held(("67", "58", "74"), figures)  # rounded to whole points
    assert held(("−86.1", "−101.6", "−70.6"), figures)  # a reference output's -86.11 [-101.64, -70.58]
    assert held(("58.5", "74.2"), figures)  # a bare interval
    assert not held(("66", "56", "75"), figures)  # the single-draw figure that drifted from the table
    assert not held(("66.8", "58.5", "74.3"), figures)


def test_every_quoted_figure_is_in_a_generated_table():
    figures = generated_figures()
    checked, unheld = 0, []
    for page in pages():
        name = page.relative_to(ROOT).as_posix()
        allowed = NOT_GENERATED.get(name, {})
        text = page.read_text(encoding="utf-8")
        for written, numbers in quoted_figures(text):
            checked += 1
            if held(numbers, figures) or _normal(written) in allowed:
                continue
            line = text.count("\n", 0, text.index(written)) + 1
            unheld.append(f"{name}:{line}: {_normal(written)}")
    assert checked >= 40, f"only {checked} figures found: has the way pages quote them changed?"
    assert not unheld, (
        "figures that no generated table (docs/evaluation*.md, docs/reference_*.txt) holds; quote the "
        "table's figure, or list a measurement no table covers in NOT_GENERATED with its reason:\n"
        + "\n".join(unheld)
    )


def test_every_listed_exception_is_still_quoted():
    stale = []
    for name, allowed in NOT_GENERATED.items():
        text = (ROOT / name).read_text(encoding="utf-8")
        written = {_normal(w) for w, _ in quoted_figures(text)}
        stale += [f"{name}: {figure}" for figure in allowed if figure not in written]
    assert not stale, "NOT_GENERATED lists figures no page quotes any more; remove them:\n" + "\n".join(stale)


def test_the_readme_quotes_no_results_figure():
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    assert not quoted_figures(text), "README.md is a front page: results live in docs/, which it links to"
