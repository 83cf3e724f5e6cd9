"""`ftsm-crane compare RUN...`: runs overlaid on shared axes (x, theta, u, S) and a metrics table.

RUN is a simulator CSV (`ftsm-crane simulate --csv`) or a rosbag2 bag (directory or its .mcap/.db3
file). Writes DIR/compare.png and DIR/metrics.md, and prints the table.
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from ftsm_crane_sim.errors import SimError
from ftsm_crane_sim.tools.reports import metrics_table, plot_compare
from ftsm_crane_sim.tools.runs import Run, load_run

__all__ = ["register", "run"]


def _labels(paths: Sequence[Path], given: Sequence[str] | None) -> list[str | None]:
    if given is None:
        return [None] * len(paths)
    if len(given) != len(paths):
        raise SimError(f"--labels needs one label per run: {len(paths)} run(s), {len(given)} label(s)")
    return list(given)


def register(sub: Any) -> None:
    p = sub.add_parser("compare", help="overlay runs (CSV or bags) and tabulate their metrics",
                       description="Overlay x, theta, u and S of several runs on shared axes and write a "
                                   "markdown table of their metrics.")
    p.add_argument("runs", nargs="+", type=Path, metavar="RUN", help="simulator CSV or rosbag2 bag")
    p.add_argument("--out", type=Path, default=Path("compare"), help="output directory (default ./compare)")
    p.add_argument("--labels", nargs="+", metavar="LABEL", help="one label per run (default: file names)")
    p.add_argument("--title", help="plot title")
    p.add_argument("--whole", action="store_true", help="bags: every sample, not only the last move")
    p.add_argument("--namespace", help="bags: the crane's namespace when a bag holds several")
    p.add_argument("--json", type=Path, help="also write the metrics as JSON (label -> metrics)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    labels = _labels(args.runs, args.labels)
    runs = [load_run(p, label=lab, whole=args.whole, namespace=args.namespace)
            for p, lab in zip(args.runs, labels, strict=True)]
    seen: dict[str, int] = {}
    for i, r in enumerate(runs):  # equal file names in different folders: keep the labels apart
        n = seen.get(r.label, 0)
        seen[r.label] = n + 1
        if n:
            runs[i] = Run(**{**r.__dict__, "label": f"{r.label} ({n + 1})"})
    metrics = [(r.label, r.metrics()) for r in runs]
    table = metrics_table(metrics)
    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    plot = plot_compare(runs, out / "compare.png", title=args.title)
    sources = "\n".join(f"- {r.label}: `{r.source}`" for r in runs)
    (out / "metrics.md").write_text(f"# Runs compared\n\n{table}\n{sources}\n\n![x, theta, u, S](compare.png)\n")
    if args.json:
        args.json.write_text(json.dumps({label: m.as_dict() for label, m in metrics}, indent=2) + "\n")
    print(table, end="")
    print(f"wrote {plot} and {out / 'metrics.md'}")
    return 0
