from __future__ import annotations

from pathlib import Path

from ftsm_crane_sim.cli import main


def test_reproduce_writes_every_figure_and_a_table(tmp_path: Path) -> None:
    assert main(["reproduce", "--out", str(tmp_path)]) == 0
    names = {p.name for p in tmp_path.glob("*.png")}
    for fig in ("fig3", "fig4", "fig5a", "fig5b", "fig6", "fig7"):
        assert any(n.startswith(fig) for n in names), fig
    report = (tmp_path / "README.md").read_text()
    assert "| Fig. 3: peak cart speed | about 1 m/s |" in report
    assert "nan" not in report.lower()
    for name in names:
        assert f"({name})" in report
