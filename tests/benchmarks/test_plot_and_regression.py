"""The benchmark tooling users read results through: the throughput plot and the CI regression check."""

from __future__ import annotations

import json

import pytest

from benchmarks import plot, regression_check


def _rec(side: str, n: int, rate: float, **kw) -> str:
    base = {"bench": "sim_step", "dynamics": "first_principles", "control": "attitude", "integrator": "euler",
            "n_worlds": n, "n_drones": 1, "n_steps_per_call": 10, "side": side,
            "drone_steps_per_s_median": rate}  # fmt: skip
    return json.dumps(base | kw)


def test_plot_takes_medians_of_the_plotted_workload_only(tmp_path):
    lines = [
        _rec("ours", 16, 1.0), _rec("ours", 16, 3.0), _rec("ours", 16, 2.0),  # median 2
        _rec("peer", 16, 5.0), _rec("ours", 16, 9.0, device="gpu"),
        _rec("ours", 16, 99.0, control="state"), _rec("ours", 16, 99.0, integrator="rk4"),
        _rec("ours", 16, 99.0, n_steps_per_call=100), _rec("ours", 16, 99.0, n_drones=4),
        json.dumps({"bench": "sim_step_latency", "side": "ours"}), "not json",
    ]  # fmt: skip
    path = tmp_path / "records.jsonl"
    path.write_text("\n".join(lines))
    curves = plot.load([path])
    assert curves == {("ours", "CPU"): {16: 2.0}, ("peer", "CPU"): {16: 5.0}, ("ours", "GPU"): {16: 9.0}}
    out = tmp_path / "t.png"
    plot.plot(curves, out, "t")
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_regression_check_fails_only_well_below_the_record(monkeypatch, tmp_path, capsys):
    record = tmp_path / "record.json"
    record.write_text(json.dumps({"ratios": {"a": 1.0, "b": 2.0}}))
    monkeypatch.setattr(regression_check, "RECORD", record)
    monkeypatch.setattr("sys.argv", ["regression_check.py"])
    monkeypatch.setattr(regression_check, "measure", lambda: {"a": 0.6, "b": 1.1})  # noise, not a regression
    assert regression_check.main() == 0
    monkeypatch.setattr(regression_check, "measure", lambda: {"a": 0.6, "b": 0.9})  # b fell below half
    assert regression_check.main() == 1
    assert "['b']" in capsys.readouterr().err


@pytest.mark.slow
def test_regression_reference_and_sim_rates_are_positive():
    ratios = regression_check.measure()
    assert set(ratios) == {"/".join(c) for c in regression_check.CONFIGS}
    assert all(r > 0 for r in ratios.values())
