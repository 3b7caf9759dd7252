"""The evaluation harness: sampling, the intended-command reference, a tiny real run, the CLI."""

from __future__ import annotations

import functools
import json
import math

import numpy as np
import pytest

from ulc_teleop.controller import commands as C
from ulc_teleop.controller.base import Controller
from ulc_teleop.evaluation.harness import (
    PROFILES,
    SCENARIOS,
    CommandSampler,
    _reach_candidates,
    evaluate,
    operational_range,
    run_seed,
)
from ulc_teleop.evaluation.metrics import METRICS, Measurement
from ulc_teleop.evaluation.report import to_markdown, write_plot
from ulc_teleop.sim_runner import make_controller

SCENARIO_KEYS = set(METRICS) | {"fall_rate", "time_to_fall", "envs", "steps", "seeds", "std", "still"}


class FakeController(Controller):
    name = "fake"
    policy_version = "fake@0"
    capabilities = ("velocity", "yaw_rate", "torso_yaw", "torso_pitch", "torso_roll", "arms")
    command_range = {"vx": (-0.2, 0.3), "torso_pitch": (-0.1, 2.0), "not_a_field": (0, 1)}

    def reset(self, state):
        pass

    def compute(self, state, command):
        raise NotImplementedError


class PerfectEnv:
    """Stands in for VectorEnv: achieves exactly the command it is fed; can fall on schedule."""

    def __init__(self, num_envs, fall_after=None):
        self.num_envs = num_envs
        self.controllers = [FakeController() for _ in range(num_envs)]
        self.fall_after = fall_after
        self.age = np.zeros(num_envs, dtype=int)

    def reset(self, mask=None):
        self.age[np.ones(self.num_envs, bool) if mask is None else mask] = 0

    def step(self, commands):
        self.age += 1
        height = commands[:, C.HEIGHT].copy()
        if self.fall_after is not None:
            height[self.age >= self.fall_after] = 0.1
        return Measurement(velocity_xy=commands[:, 0:2].copy(), yaw_rate=commands[:, 2].copy(), height=height,
                           torso=commands[:, C.TORSO].copy(), arms=commands[:, C.ARMS].copy(), tilt=np.zeros(self.num_envs))


def test_operational_range_intersects_and_holds_missing_capabilities():
    low, high = operational_range(FakeController())
    assert (low[0], high[0]) == (-0.2, 0.3)  # command_range ∩ command space
    assert (low[1], high[1]) == tuple(C.LOWER[1:2]) + tuple(C.UPPER[1:2])  # capability without a range: full space
    i = C.index("torso_pitch")
    assert (low[i], high[i]) == (-0.1, C.UPPER[i])
    assert low[C.HEIGHT] == high[C.HEIGHT] == C.DEFAULT[C.HEIGHT]  # lacking: held at the default
    assert np.all(low[C.ARMS] >= C.LOWER[C.ARMS]) and np.all(high[C.ARMS] <= C.UPPER[C.ARMS])
    assert np.all(low[C.ARMS] <= C.DEFAULT[C.ARMS]) and np.all(high[C.ARMS] >= C.DEFAULT[C.ARMS])


def test_edge_sampling_puts_torso_fields_near_the_extremes():
    sampler = CommandSampler(FakeController(), "edge", np.random.default_rng(0))
    goals = sampler.sample(500)
    for name in ("torso_yaw", "torso_roll", "torso_pitch"):
        i = C.index(name)
        d = C.DEFAULT[i]
        extreme = np.where(goals[:, i] > d, sampler.high[i], sampler.low[i])
        fraction = (goals[:, i] - d) / (extreme - d)
        assert np.all((fraction >= 0.8 - 1e-12) & (fraction <= 1.0 + 1e-12)), name
        assert np.any(goals[:, i] > d) and np.any(goals[:, i] < d)
    assert np.all(goals[:, C.HEIGHT] == C.DEFAULT[C.HEIGHT])


def test_errors_are_against_the_intended_command():
    # Perfect tracking of the fed (effective) command: zero error without the delay...
    whole = run_seed(PerfectEnv(2), SCENARIOS["whole"], steps=150, episode_steps=150, seed=0)
    for metric in ("E_v", "E_w", "E_y", "E_p", "E_r", "E_a"):
        assert whole[metric] == pytest.approx(0.0, abs=1e-12)
    assert whole["E_h"] is None
    # ...but the delayed-release lag counts as error in the mutation scenario.
    mutation = run_seed(PerfectEnv(2), SCENARIOS["mutation"], steps=150, episode_steps=150, seed=0)
    assert mutation["E_v"] > 1e-3 and mutation["E_a"] > 1e-4
    assert whole["fall_rate"] == 0.0 and whole["time_to_fall"] is None and whole["episodes"] == 2


def test_an_observer_sees_every_step_with_the_upright_mask():
    seen = []
    run_seed(PerfectEnv(3, fall_after=40), SCENARIOS["whole"], steps=100, episode_steps=50, seed=1,
             observe=lambda intended, measurement, upright: seen.append((intended.copy(), measurement.height, upright)))
    assert len(seen) == 100
    for intended, height, upright in seen:
        assert intended.shape == (3, C.DIM)
        np.testing.assert_array_equal(upright, height > 0.2)
    assert not seen[39][2].any() and seen[38][2].all()  # the 40th step of an episode falls


def test_the_result_carries_what_a_robot_standing_still_would_score():
    result = run_seed(PerfectEnv(2), SCENARIOS["whole"], steps=150, episode_steps=150, seed=0)
    still = result["still"]
    # The fake controller's velocity range is vx [-0.2, 0.3], vy the full space: a still robot's error is the speed asked.
    assert 0.05 < still["E_v"] < 0.5 and still["E_w"] > 0.05 and still["E_a"] > 0.01
    assert still["E_h"] is None  # the fake controller offers no height
    assert result["E_v"] == pytest.approx(0.0, abs=1e-12)


def test_falls_end_episodes_and_late_restarts_are_not_counted():
    result = run_seed(PerfectEnv(3, fall_after=40), SCENARIOS["whole"], steps=100, episode_steps=50, seed=1)
    # Each env: episode 1 falls at 0.8 s (step 40); episode 2 starts at step 40 and fits
    # (40 + 50 <= 100) and falls at step 80; episode 3 starts at 80, does not fit: not counted.
    assert result["episodes"] == 6 and result["falls"] == 6
    assert result["fall_rate"] == 1.0
    assert result["time_to_fall"] == pytest.approx(0.8)
    assert result["samples"] == 3 * (100 - 2)  # the falling steps are not counted


def test_reach_candidates_step_outward():
    candidates = _reach_candidates(["height", "torso_roll"], 4)
    heights = [v for a, s, v in candidates if a == "height"]
    assert len(heights) == 4 and heights[-1] == pytest.approx(C.LOWER[C.HEIGHT])  # no room above the default
    assert np.all(np.diff(heights) < 0)
    rolls = [(s, v) for a, s, v in candidates if a == "torso_roll"]
    assert [v for s, v in rolls if s > 0][-1] == pytest.approx(C.UPPER[C.index("torso_roll")])
    assert len(rolls) == 8


def test_profiles_exist():
    assert set(PROFILES) == {"quick", "default", "paper"}
    assert PROFILES["paper"].envs == 1024 and PROFILES["paper"].steps == 50_000


@pytest.fixture(scope="module")
def tiny_result():
    return evaluate(functools.partial(make_controller, "baseline"), "whole", "quick",
                    envs=1, steps=100, seeds=1, reach_points=1)


def test_tiny_baseline_run_schema_and_values(tiny_result):
    result = json.loads(json.dumps(tiny_result))  # JSON-serializable
    assert result["controller"] == "baseline"
    assert result["policy"]
    assert set(result["scenarios"]) == {"whole"}
    whole = result["scenarios"]["whole"]
    assert SCENARIO_KEYS <= set(whole)
    assert (whole["envs"], whole["steps"], whole["seeds"]) == (1, 100, 1)
    for metric in ("E_v", "E_w", "E_y", "E_p", "E_r", "E_a"):
        assert math.isfinite(whole[metric]) and whole[metric] >= 0.0, metric
    assert whole["E_h"] is None  # the baseline has no height control
    assert 0.0 <= whole["fall_rate"] <= 1.0
    assert set(whole["std"]) >= set(METRICS) | {"fall_rate", "time_to_fall"}
    assert set(result["reachable"]) == {"height", "torso_yaw", "torso_pitch", "torso_roll"}
    assert result["reachable"]["height"] is None
    for axis in ("torso_yaw", "torso_pitch", "torso_roll"):
        low, high = result["reachable"][axis]
        assert low <= 0.0 <= high


def test_report_markdown_and_png(tiny_result, tmp_path):
    text = to_markdown(tiny_result)
    assert "| whole |" in text and "E_v (m/s)" in text and " / " in text
    still_table = text.split("standing still")[1]
    assert f"| whole | {tiny_result['scenarios']['whole']['still']['E_v']:.3f} |" in still_table
    path = write_plot(tiny_result, tmp_path / "plot.png")
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_cli_eval_writes_json_and_markdown(tmp_path):
    from ulc_teleop.cli import main

    out, md = tmp_path / "eval.json", tmp_path / "eval.md"
    rc = main(["eval", "--controller", "baseline", "--scenario", "mutation", "--profile", "quick", "--envs", "1",
               "--steps", "50", "--seeds", "1", "--no-reach", "--json", str(out), "--markdown", str(md)])
    assert rc == 0
    result = json.loads(out.read_text())
    assert set(result["scenarios"]) == {"mutation"} and SCENARIO_KEYS <= set(result["scenarios"]["mutation"])
    assert "| mutation |" in md.read_text()


def test_cli_eval_without_a_trained_policy_exits_2(tmp_path, monkeypatch, capsys):
    import ulc_teleop.sim_runner as sim_runner
    from ulc_teleop.cli import main

    def missing(name, policy=None, trained_ranges=False):
        raise FileNotFoundError("no trained ULC policy shipped")

    monkeypatch.setattr(sim_runner, "make_controller", missing)
    assert main(["eval", "--controller", "ulc", "--json", str(tmp_path / "x.json")]) == 2
    assert "no trained ULC policy" in capsys.readouterr().err
    assert not (tmp_path / "x.json").exists()
