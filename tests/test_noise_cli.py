"""Measurement options of `hmhs run`/`evaluate`/`falsify` and the [measurement] table (issue 10)."""

from __future__ import annotations

import json

import pytest
from typer.testing import CliRunner

from hmhs import config
from hmhs.cli import app
from hmhs.errors import ConfigError


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--speed-error", "-1"], "error: --speed-error: must be finite and >= 0 (got -1.0)"),
        (["--measurement-delay", "0.15"],
         "error: --measurement-delay: must be a multiple of dt = 0.1 (seconds) (got 0.15)"),
        (["--error-policy", "gauss"], "error: --error-policy: must be one of"),
    ],
)
@pytest.mark.parametrize("command", [["run", "intersection"], ["evaluate", "intersection"],
                                     ["falsify", "intersection"]])
def test_bad_measurement_options_fail_in_one_line(tmp_path, command, args, message):
    res = CliRunner().invoke(app, [*command, "--out", str(tmp_path / "x"), *args])
    assert res.exit_code == 2
    assert res.output.strip().startswith(message) and len(res.output.strip().splitlines()) == 1
    assert not (tmp_path / "x").exists()


def test_run_with_measurement_errors(tmp_path):
    out = tmp_path / "run"
    res = CliRunner().invoke(app, ["run", "intersection", "--out", str(out), "--duration", "25",
                                   "--no-figures", "--position-error", "0.25", "--speed-error", "0.05",
                                   "--error-policy", "bias"])
    assert res.exit_code == 0, res.output
    s = json.loads((out / "summary.json").read_text())
    assert s["collision"] is False
    m = s["measurement"]
    assert m["position_error"] == 0.25 and m["robust"] is True and "errors_ignored" in m
    assert "measurement: 0.25 m / 0.05 m/s" in res.output


def _with_measurement(table: str) -> str:
    return config.example_path("intersection").read_text() + "\n[measurement]\n" + table


def test_measurement_table_is_validated_and_used():
    model = config.loads(_with_measurement('position_error = [0.1, 0.5]\nspeed_error = 0.05\n'
                                           'measurement_delay = 0.2\nenvelope = [-3.0, 2.5]\n'))
    setting = model.measurement
    assert setting.model.position_error == (0.1, 0.5) and setting.model.delay_steps(model.dt) == (2, 0)
    assert setting.envelope == (-3.0, 2.5)
    assert model.campaign_spec().measurement == setting
    res = model.run()
    assert not res.collision.any()
    for table, msg in (("measurement_delay = 0.25\n", "measurement.measurement_delay: must be a multiple"),
                       ("speed_error = -1\n", "measurement.speed_error: must be finite and >= 0"),
                       ("envelope = [1.0, -1.0]\n", "measurement.envelope: must satisfy low < high"),
                       ("error_policy = 'x'\n", "measurement.error_policy"),
                       ("speed_eror = 0.1\n", "measurement.speed_eror")):
        with pytest.raises(ConfigError) as info:
            config.loads(_with_measurement(table))
        assert str(info.value).startswith(msg), str(info.value)
