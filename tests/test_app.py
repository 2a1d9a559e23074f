"""Application layer (``hmhs.app``): output paths checked before any work, default folders,
one source of truth for the intersection campaign, layering of ``import hmhs``."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from hmhs import config
from hmhs.cli import main


def cli(capsys, monkeypatch, *args: str) -> tuple[int, str, str]:
    monkeypatch.setattr(sys, "argv", ["hmhs", *args])
    with pytest.raises(SystemExit) as info:
        main()
    captured = capsys.readouterr()
    return int(info.value.code or 0), captured.out, captured.err


# every command that writes, with the cheapest arguments; OUT is replaced by the bad path
WRITERS = [
    ["run", "intersection", "--duration", "1", "--no-figures", "--out", "OUT"],
    ["run", "--config", "EXAMPLE", "--duration", "1", "--no-figures", "--out", "OUT"],
    ["evaluate", "intersection", "--episodes", "2", "--duration", "1", "--no-progress", "--out", "OUT"],
    ["evaluate", "--config", "EXAMPLE", "--episodes", "2", "--duration", "1", "--no-progress",
     "--out", "OUT"],
    ["falsify", "intersection", "--corners", "2", "--sobol", "2", "--de-maxiter", "0", "--no-controls",
     "--horizon", "1", "--out", "OUT"],
    ["figure", "example3", "--no-progress", "--out", "OUT"],
]


@pytest.mark.parametrize("bad", ["file", "below-file", "proc"])
@pytest.mark.parametrize("args", WRITERS, ids=[" ".join(a[:2]) for a in WRITERS])
def test_unwritable_out_exits_2_with_one_line_before_any_work(tmp_path, capsys, monkeypatch, args, bad):
    blocker = tmp_path / "a-file"
    blocker.write_text("x")
    out = {"file": str(blocker), "below-file": str(blocker / "x"), "proc": "/proc/hmhs-x"}[bad]
    example = str(config.example_path("intersection"))
    argv = [out if a == "OUT" else example if a == "EXAMPLE" else a for a in args]
    code, stdout, err = cli(capsys, monkeypatch, *argv)
    assert code == 2, err
    assert err.count("\n") == 1 and err.startswith("error: --out:"), err
    assert stdout == "", stdout  # no banner, no table: nothing ran


def test_init_refuses_a_folder_and_an_existing_file(tmp_path, capsys, monkeypatch):
    code, _, err = cli(capsys, monkeypatch, "init", str(tmp_path))
    assert code == 2 and "is a folder" in err and err.count("\n") == 1
    target = tmp_path / "s.toml"
    target.write_text("x")
    code, _, err = cli(capsys, monkeypatch, "init", str(target))
    assert code == 2 and "--force" in err
    code, _, err = cli(capsys, monkeypatch, "init", "/proc/hmhs.toml")
    assert code == 2 and "/proc" in err


@pytest.mark.parametrize("name", config.example_names())
def test_init_example_writes_the_shipped_file(tmp_path, capsys, monkeypatch, name):
    monkeypatch.chdir(tmp_path)
    code, out, err = cli(capsys, monkeypatch, "init", "--example", name)
    assert code == 0, err
    written = tmp_path / f"{name}.toml"
    assert written.read_text() == config.example_path(name).read_text()
    assert config.load(written).name == name
    code, _, err = cli(capsys, monkeypatch, "init", "--example", "nope")
    assert code == 2 and "must be one of" in err


def test_evaluate_without_out_writes_the_default_folder_and_says_where(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    code, out, err = cli(capsys, monkeypatch, "evaluate", "intersection", "--episodes", "4",
                         "--duration", "2", "--supervisor", "estimator", "--no-progress")
    assert code == 0, err
    folder = Path("runs/intersection/evaluate")
    assert (tmp_path / folder / "metrics.json").is_file()
    assert f"wrote {folder}/" in out


def test_evaluate_builtin_and_config_file_run_the_same_campaign(tmp_path, capsys, monkeypatch):
    """Issue 11 item 4: one source of truth (the shipped file's [campaign])."""
    args = ["--episodes", "6", "--chunk-size", "3", "--seed", "5", "--no-progress"]
    code, out_a, err = cli(capsys, monkeypatch, "evaluate", "intersection", *args, "--out",
                           str(tmp_path / "a"))
    assert code == 0, err
    code, out_b, err = cli(capsys, monkeypatch, "evaluate", "--config",
                           str(config.example_path("intersection")), *args, "--out", str(tmp_path / "b"))
    assert code == 0, err
    a = json.loads((tmp_path / "a" / "metrics.json").read_text())
    b = json.loads((tmp_path / "b" / "metrics.json").read_text())
    assert a["campaign"]["steps"] == b["campaign"]["steps"] == 600
    assert a["supervisors"] == b["supervisors"]
    assert "6 episodes x 600 steps" in out_a and "6 episodes x 600 steps" in out_b


def test_bad_workers_is_refused_before_the_banner(tmp_path, capsys, monkeypatch):
    code, out, err = cli(capsys, monkeypatch, "evaluate", "intersection", "--workers", "-1",
                         "--episodes", "2", "--out", str(tmp_path))
    assert code == 2 and err.startswith("error: --workers:") and err.count("\n") == 1
    assert out == "" and "LocalCluster" not in err


def test_figure_bad_u_min_before_work(tmp_path, capsys, monkeypatch):
    code, out, err = cli(capsys, monkeypatch, "figure", "example3", "--u-min", "1.5", "--out",
                         str(tmp_path))
    assert code == 2 and err.startswith("error: --u-min:") and out == ""
    assert not list(tmp_path.iterdir())


def test_import_hmhs_loads_neither_the_campaign_nor_the_examples_nor_the_app():
    code = ("import sys, hmhs; bad = [m for m in sys.modules if m.startswith(('hmhs.campaign', "
            "'hmhs.examples', 'hmhs.app', 'hmhs.config', 'hmhs.plot', 'dask', 'distributed'))]; "
            "print(bad); assert not bad; assert hmhs.CampaignSpec.__name__ == 'CampaignSpec'")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         env={**__import__("os").environ})
    assert res.returncode == 0, res.stdout + res.stderr


def test_library_modules_do_not_import_the_application_layer_or_examples():
    """Layering: nothing below hmhs.app imports it; the library core does not import examples."""
    src = Path(__file__).resolve().parents[1] / "src" / "hmhs"
    core = [p for p in src.rglob("*.py")
            if not {"app", "examples"} & set(p.relative_to(src).parts)
            and p.name not in ("cli.py", "__main__.py")]
    for path in core:
        text = path.read_text(encoding="utf-8")
        assert "from hmhs.examples" not in text and "import hmhs.examples" not in text, path
    for path in src.rglob("*.py"):
        if "app" not in path.relative_to(src).parts and path.name != "cli.py":
            text = path.read_text(encoding="utf-8")
            assert "from hmhs.app" not in text and "import hmhs.app" not in text, path
