"""Writing an evaluation result: JSON, a Markdown table, a PNG bar plot.

The plot is drawn with Pillow (matplotlib is not a dependency): one group of
bars per metric, one bar per scenario, with a ±std whisker; a missing metric
(capability not offered) is marked "/".
"""

from __future__ import annotations

import json
from pathlib import Path

from ulc_teleop import report_json
from ulc_teleop.evaluation.harness import REACH_HOLD_SECONDS, REACH_TOLERANCE
from ulc_teleop.evaluation.metrics import FALL_HEIGHT, FALL_TILT, METRICS

UNITS = {"E_v": "m/s", "E_w": "rad/s", "E_h": "m", "E_y": "rad", "E_p": "rad", "E_r": "rad", "E_a": "rad"}
REACH_UNITS = {"height": "m", "torso_yaw": "rad", "torso_pitch": "rad", "torso_roll": "rad"}
PLOT_KEYS = METRICS + ("fall_rate",)
_COLOURS = [(31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40), (148, 103, 189), (140, 86, 75)]


def write_json(result: dict, path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(report_json.dumps(result, indent=2) + "\n")
    return path


def _cell(value, std=None, digits: int = 3) -> str:
    if value is None:
        return "/"
    if std is None:
        return f"{value:.{digits}f}"
    return f"{value:.{digits}f} ± {std:.{digits}f}"


def to_markdown(result: dict) -> str:
    scenarios = result.get("scenarios", {})
    lines = [f"# Tracking accuracy: {result.get('controller', '?')}", ""]
    lines.append(f"Policy: `{result.get('policy') or '-'}`; profile `{result.get('profile', '?')}`.")
    if scenarios:
        any_s = next(iter(scenarios.values()))
        lines.append(f"Per scenario: {any_s['envs']} envs × {any_s['steps']} control steps (50 Hz) × {any_s['seeds']} seeds; "
                     "mean ± std over seeds.")
    lines += [
        "Errors are mean absolute errors against the command the operator intended (quintic-interpolated, "
        "before delayed release); \"/\" marks a capability the controller does not offer. "
        f"A fall (pelvis < {FALL_HEIGHT:g} m or tilt > {FALL_TILT:g} rad) ends the episode.",
        "",
    ]
    header = ["Scenario"] + [f"{m} ({UNITS[m]})" for m in METRICS] + ["Fall rate", "Time to fall (s)"]
    lines.append("| " + " | ".join(header) + " |")
    lines.append("|" + "|".join(["---"] * len(header)) + "|")
    for name, row in scenarios.items():
        std = row.get("std", {})
        cells = [name] + [_cell(row.get(m), std.get(m)) for m in METRICS]
        cells += [_cell(row.get("fall_rate"), std.get("fall_rate"), 2), _cell(row.get("time_to_fall"), std.get("time_to_fall"), 2)]
        lines.append("| " + " | ".join(cells) + " |")
    still_rows = {name: row["still"] for name, row in scenarios.items() if row.get("still")}
    if still_rows:
        lines += ["", "A robot standing still at the default pose, under the same commands, would score "
                  "(an error near this means the command was ignored):", "",
                  "| Scenario | " + " | ".join(METRICS) + " |", "|" + "|".join(["---"] * (len(METRICS) + 1)) + "|"]
        for name, still in still_rows.items():
            lines.append(f"| {name} | " + " | ".join(_cell(still.get(m)) for m in METRICS) + " |")
    reachable = result.get("reachable") or {}
    if reachable:
        lines += ["", "## Reachable range", "",
                  f"Held within tolerance ({REACH_TOLERANCE['height']:g} m / {REACH_TOLERANCE['torso_yaw']:g} rad) for "
                  f"{REACH_HOLD_SECONDS:g} s without falling, standing; \"/\": not offered.", "",
                  "| Axis | Min | Max |", "|---|---|---|"]
        for axis, bounds in reachable.items():
            unit = REACH_UNITS.get(axis, "")
            if bounds is None:
                lines.append(f"| {axis} ({unit}) | / | / |")
            else:
                lines.append(f"| {axis} ({unit}) | {bounds[0]:.3f} | {bounds[1]:.3f} |")
    if "wall_s" in result:
        lines += ["", f"Wall time: {result['wall_s']:.1f} s."]
    return "\n".join(lines) + "\n"


def write_markdown(result: dict, path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(to_markdown(result))
    return path


def _font(size: int):
    from PIL import ImageFont

    try:
        return ImageFont.load_default(size=size)
    except TypeError:  # Pillow without FreeType sizes
        return ImageFont.load_default()


def write_plot(result: dict, path, width: int = 1100, height: int = 520) -> Path:
    """Grouped bar chart of every metric per scenario (PNG, drawn with Pillow)."""
    from PIL import Image, ImageDraw

    scenarios = result.get("scenarios", {})
    names = list(scenarios)
    image = Image.new("RGB", (width, height), "white")
    draw = ImageDraw.Draw(image)
    font, small = _font(14), _font(11)
    left, right, top, bottom = 60, 20, 50, 70
    plot_w, plot_h = width - left - right, height - top - bottom
    draw.text((left, 15), f"Tracking errors: {result.get('controller', '?')} (profile {result.get('profile', '?')})", fill="black", font=font)

    values = [(row.get(k) or 0.0) + ((row.get("std") or {}).get(k) or 0.0) for row in scenarios.values() for k in PLOT_KEYS]
    ymax = max(values + [1e-6]) * 1.15
    # Axis and grid.
    draw.line([(left, top), (left, top + plot_h), (left + plot_w, top + plot_h)], fill="black")
    for k in range(6):
        y = top + plot_h - plot_h * k / 5
        draw.line([(left - 4, y), (left + plot_w, y)], fill=(225, 225, 225) if k else "black")
        draw.text((5, y - 7), f"{ymax * k / 5:.2f}", fill="black", font=small)
    group_w = plot_w / len(PLOT_KEYS)
    bar_w = group_w * 0.8 / max(1, len(names))
    for g, key in enumerate(PLOT_KEYS):
        x0 = left + g * group_w + group_w * 0.1
        label = f"{key} ({UNITS[key]})" if key in UNITS else "fall rate"
        draw.text((x0, top + plot_h + 8), label, fill="black", font=small)
        for s, name in enumerate(names):
            row = scenarios[name]
            bx = x0 + s * bar_w
            value = row.get(key)
            if value is None:
                draw.text((bx + bar_w / 2 - 3, top + plot_h - 16), "/", fill="black", font=font)
                continue
            y = top + plot_h - plot_h * value / ymax
            draw.rectangle([bx + 1, y, bx + bar_w - 1, top + plot_h], fill=_COLOURS[s % len(_COLOURS)])
            std = (row.get("std") or {}).get(key)
            if std:
                cx = bx + bar_w / 2
                y_hi, y_lo = top + plot_h - plot_h * (value + std) / ymax, top + plot_h - plot_h * max(0.0, value - std) / ymax
                draw.line([(cx, y_hi), (cx, y_lo)], fill="black")
                draw.line([(cx - 3, y_hi), (cx + 3, y_hi)], fill="black")
    _legend(draw, names, left, height - 28, 130, font)
    return _save(image, path)


def _legend(draw, names, x: float, y: float, spacing: float, font) -> None:
    for i, name in enumerate(names):
        lx = x + i * spacing
        draw.rectangle([lx, y, lx + 14, y + 14], fill=_COLOURS[i % len(_COLOURS)])
        draw.text((lx + 20, y - 1), name, fill="black", font=font)


def _save(image, path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    image.save(path, format="PNG")
    return path


CURVES = ("alpha2", "alpha3", "kernel_velocity", "kernel_height", "kernel_upper", "kernel_torso")


def current_history(records: list[dict]) -> list[dict]:
    """The log lines the run's current checkpoint descends from.

    A run resumed from an older checkpoint (a rollback, logged as an
    ``intervention``) logs its env steps again from there; the chunks logged
    after that checkpoint the first time are superseded (they stay in the file).
    """
    kept: list[tuple[int, dict]] = []
    steps = 0
    for record in records:
        steps = record.get("env_steps", steps)  # a hand-written note without counters sits where it was written
        while kept and kept[-1][0] > steps:
            kept.pop()
        kept.append((steps, record))
    return [record for _, record in kept]


def write_training_curves(log_path, path, width: int = 1100, height: int = 480) -> Path:
    """Curriculum α and the gates' tracking kernels against env steps, from a run's train_log.jsonl (PNG)."""
    from PIL import Image, ImageDraw

    records = current_history([json.loads(line) for line in Path(log_path).read_text().splitlines() if line.strip()])
    records = [r for r in records if r.get("phase") == "ppo" and "kernel_velocity" in r and r["kernel_velocity"] > 0]
    image = Image.new("RGB", (width, height), "white")
    draw = ImageDraw.Draw(image)
    font, small = _font(14), _font(11)
    left, right, top, bottom = 60, 20, 50, 70
    plot_w, plot_h = width - left - right, height - top - bottom
    draw.text((left, 15), f"Training: {Path(log_path).parent.name} (PPO phase; kernels are the curriculum gates' averages)",
              fill="black", font=font)
    draw.line([(left, top), (left, top + plot_h), (left + plot_w, top + plot_h)], fill="black")
    for k in range(6):
        y = top + plot_h - plot_h * k / 5
        draw.line([(left - 4, y), (left + plot_w, y)], fill=(225, 225, 225) if k else "black")
        draw.text((20, y - 7), f"{k / 5:.1f}", fill="black", font=small)
    if records:
        steps = [r["env_steps"] for r in records]
        lo, hi = min(steps), max(max(steps), min(steps) + 1)
        for k in range(6):
            x = left + plot_w * k / 5
            draw.text((x - 20, top + plot_h + 8), f"{(lo + (hi - lo) * k / 5) / 1e6:.1f} M", fill="black", font=small)
        for c, key in enumerate(CURVES):
            points = [(left + plot_w * (r["env_steps"] - lo) / (hi - lo), top + plot_h * (1 - min(max(r.get(key, 0.0), 0.0), 1.0)))
                      for r in records]
            if len(points) > 1:
                draw.line(points, fill=_COLOURS[c % len(_COLOURS)], width=2)
    draw.text((left + plot_w / 2 - 30, top + plot_h + 24), "env steps", fill="black", font=small)
    _legend(draw, CURVES, left, height - 22, 170, font)
    return _save(image, path)
