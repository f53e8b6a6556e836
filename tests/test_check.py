"""``quadsim check``: every judged check passes, and the course model's departure is reported."""

from __future__ import annotations

import json

from quadsim.check import run_checks
from quadsim.cli import main


def test_all_linearization_checks_pass(mj_model):
    rows, hover = run_checks(mj_model)
    failed = [r for r in rows if not r.passed]
    assert not failed, failed
    pairs = {r.pair for r in rows}
    assert {"course AD vs finite differences", "rigid AD vs finite differences", "rigid vs MuJoCo",
            "rigid vs mjd_transitionFD", "course vs MuJoCo"} <= pairs
    assert hover["A"].shape == (12, 12) and hover["B"].shape == (12, 4)


def test_course_model_is_judged_at_hover_and_reported_elsewhere(mj_model):
    rows, _ = run_checks(mj_model)
    course = [r for r in rows if r.pair == "course vs MuJoCo" and r.quantity == "A, B"]
    hover = [r for r in course if r.point == "hover"]
    away = [r for r in course if r.point != "hover"]
    assert hover[0].tolerance is not None and hover[0].error < 1e-6
    assert all(r.tolerance is None for r in away)
    assert min(r.error for r in away) > 0.1  # theta_dot = omega is wrong once tilted


def test_check_cli_json(capsys):
    assert main(["check", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["passed"] is True
    assert abs(out["hover"]["A"][6][4] - 9.81) < 1e-9
