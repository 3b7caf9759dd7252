"""Report helpers: which training-log lines the curves draw."""

from __future__ import annotations

from ulc_teleop.evaluation.report import current_history


def test_a_rollback_supersedes_the_chunks_logged_after_its_checkpoint():
    log = [{"env_steps": s} for s in (10, 20, 30, 40)] + [{"env_steps": 20, "intervention": "rolled back"}] + [{"env_steps": 25}]
    assert [r["env_steps"] for r in current_history(log)] == [10, 20, 20, 25]
    assert current_history(log)[2]["intervention"] == "rolled back"
    assert current_history([{"env_steps": 5}, {"env_steps": 5}]) == [{"env_steps": 5}, {"env_steps": 5}]


def test_a_note_without_counters_stays_where_it_was_written():
    log = [{"env_steps": 10}, {"note": "by hand"}, {"env_steps": 20}, {"env_steps": 5}]
    assert current_history(log) == [{"env_steps": 5}]
    assert current_history(log[:3]) == log[:3]
