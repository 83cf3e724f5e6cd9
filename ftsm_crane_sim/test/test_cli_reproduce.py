from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np

from ftsm_crane_control.core.paper import PAPER, verdict
from ftsm_crane_sim.core.simulator import Scenario, simulate
from ftsm_crane_sim.tools.cli import main
from ftsm_crane_sim.tools.cmd_reproduce import deadband_sentence, law_order_sentence, rope_sentence


def test_reproduce_writes_every_figure_and_a_table(tmp_path: Path) -> None:
    assert main(["reproduce", "--out", str(tmp_path)]) == 0
    names = {p.name for p in tmp_path.glob("*.png")}
    for fig in ("fig3", "fig4", "fig5a", "fig5b", "fig6", "fig7"):
        assert any(n.startswith(fig) for n in names), fig
    report = (tmp_path / "README.md").read_text()
    assert "| Fig. 3: peak cart speed | about 1 m/s |" in report and "| agrees (" in report
    assert "nan" not in report.lower()
    for name in names:
        assert f"({name})" in report


def test_report_sentences_follow_the_numbers(tmp_path: Path) -> None:
    assert main(["reproduce", "--out", str(tmp_path)]) == 0
    report = (tmp_path / "README.md").read_text()
    base = Scenario()
    short = simulate(replace(base, plant_crane=base.plant_crane.replace(l=0.8)))
    swing = float(np.max(np.abs(short.theta)))
    assert f"l = 0.8 m swings {swing:.3g} rad against the paper's up to 0.5 rad" in report
    residual = {}
    for d in (0.5, 1.0, 1.5):
        r = simulate(replace(base, plant=base.plant.replace(deadband=d)))
        residual[d] = float(np.max(np.abs(r.theta[r.t >= 6.0])))
    grows = residual[0.5] < residual[1.0] < residual[1.5]
    assert ("grows with Δ, as the paper says" in report) == grows
    assert ("does not always grow with Δ" in report) == (not grows)
    assert "is reproduced" not in report


def test_deadband_sentence_says_whether_the_order_holds() -> None:
    assert "grows with Δ, as the paper says" in deadband_sentence({0.5: 0.003, 1.0: 0.004, 1.5: 0.005})
    text = deadband_sentence({0.5: 0.0033, 1.0: 0.0059, 1.5: 0.0052})
    assert "does not always grow" in text and "Δ = 1.5 V swings 12 % less than Δ = 1 V" in text
    assert "within the band" in text
    assert "not all within the band" in deadband_sentence({0.5: 0.003, 1.0: 0.004, 1.5: 0.05})


def test_rope_and_law_order_sentences_say_by_how_much() -> None:
    text = rope_sentence({0.8: 0.311, 1.0: 0.265, 1.2: 0.234})
    assert "38 % less (outside the band 0.4-0.6 rad)" in text and "the largest of the three" in text
    assert "the same (within the band" in rope_sentence({0.8: 0.5, 1.0: 0.3, 1.2: 0.2})
    assert "not the largest: l = 1.2 m" in rope_sentence({0.8: 0.45, 1.0: 0.3, 1.2: 0.5})
    assert "as in the paper" in law_order_sentence({"ftsm": 3.5, "tsm": 4.5, "smc": 5.0})
    text = law_order_sentence({"ftsm": 3.54, "tsm": 5.04, "smc": 3.86})
    assert "this project FTSM < SMC < TSM (FTSM 3.54 s, TSM 5.04 s, SMC 3.86 s)" in text and "FTSM is first" in text


def test_verdicts_come_from_the_bands() -> None:
    fig = PAPER["step.settling_time"]
    assert verdict(fig, 3.54) == "agrees (1 % more)"
    assert verdict(fig, 4.2) == "differs: 20 % more than 3.5 s (band 3-4 s)"
    assert verdict(PAPER["trapezoid.peak_swing"], 0.1).startswith("differs")
    assert verdict(PAPER["trapezoid.voltage"], 2.5, low=-0.4) == "agrees (within)"
    assert verdict(PAPER["trapezoid.voltage"], 2.5, low=-3.0).startswith("differs")
