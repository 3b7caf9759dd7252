"""Print the tracking-accuracy comparison (paper rows + our eval JSONs) as markdown.

    python benchmarks/results_table.py docs/eval_baseline_quick.json docs/eval_ulc_quick.json
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

METRICS = ("E_v", "E_w", "E_h", "E_y", "E_p", "E_r", "E_a")
PAPER_WHOLE = {
    "ULC (paper)": (0.10, 0.12, 0.02, 0.05, 0.06, 0.05, 0.04),
    "HOMIE, 3-DoF waist (paper)": (0.14, 0.17, 0.04, 0.09, 0.15, 0.14, 0.12),
}


def _cell(value, std=None) -> str:
    if value is None:
        return "/"
    return f"{value:.3f}" if std is None else f"{value:.3f} ± {std:.3f}"


def main(paths: list[str]) -> None:
    results = [json.loads(Path(p).read_text()) for p in paths]
    print("| controller | scenario | " + " | ".join(METRICS) + " | fall rate |")
    print("|---|---|" + "---|" * (len(METRICS) + 1))
    for name, row in PAPER_WHOLE.items():
        print(f"| {name} | whole | " + " | ".join(f"{v:.2f}" for v in row) + " | |")
    for result in results:
        for scenario, s in result["scenarios"].items():
            cells = [_cell(s[m], s["std"].get(m)) for m in METRICS]
            print(f"| {result['controller']} | {scenario} | " + " | ".join(cells) + f" | {_cell(s['fall_rate'], s['std'].get('fall_rate'))} |")
    print()
    print("| controller | height (m) | torso yaw (rad) | torso pitch (rad) | torso roll (rad) |")
    print("|---|---|---|---|---|")
    for result in results:
        r = result["reachable"]
        cells = ["/" if r[k] is None else f"[{r[k][0]:.2f}, {r[k][1]:.2f}]" for k in ("height", "torso_yaw", "torso_pitch", "torso_roll")]
        print(f"| {result['controller']} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main(sys.argv[1:])
