"""The CLI's contract: every user error exits 2 with one line on stderr and no traceback, the
output-folder policy holds for every command, and the summaries say what they measure."""

import subprocess
import sys
from pathlib import Path

import pytest

from jaxcool._summaries import sweep_lines, sweep_warning, tune_lines, verdict
from jaxcool.cli import build_parser, main

ROOT = Path(__file__).resolve().parents[1]
TUNE = str(ROOT / "tuning/paper-test2-backstepping.toml")
PARETO = str(ROOT / "tuning/pareto-paper-test2.toml")


@pytest.fixture(scope="module")
def bad(tmp_path_factory):
    d = tmp_path_factory.mktemp("bad")
    (d / "bin.toml").write_bytes(b"\xc0\xc1\x00")
    (d / "empty.toml").write_text("")
    (d / "heavy.toml").write_text('[pump]\nJ = "heavy"\n')
    (d / "pump3.toml").write_text("pump = 3\n")
    (d / "afile").write_text("x")
    chain = (ROOT / "tuning/paper-test2-backstepping.toml").read_text()
    (d / "chain.toml").write_text(chain.replace('name = "adam"', 'name = "chain"'))
    return d


# (argv, words the one line must contain); {d}: the fixture folder
BAD = [
    (["simulate", "--params", "{d}/bin.toml"], ["bin.toml", "UTF-8"]),
    (["simulate", "--params", "{d}/empty.toml"], ["empty.toml", "empty"]),
    (["simulate", "--params", "{d}/heavy.toml"], ["heavy.toml", "pump.J", "heavy"]),
    (["simulate", "--params", "{d}/pump3.toml"], ["pump3.toml", "'pump'", "table"]),
    (["simulate", "--set", "=3"], ["--set", "empty"]),
    (["simulate", "--set", "pump.Jx=1"], ["pump.Jx", "pump.J"]),
    (["simulate", "--gain", "K_e=-1"], ["K_e", "> 0"]),
    (["simulate", "--gain", "K_e=0"], ["K_e", "> 0"]),
    (["simulate", "--gain", "K_e=nan"], ["K_e"]),
    (["simulate", "--controller", "pid", "--gain", "K_P=-0.1"], ["K_P", ">= 0"]),
    (["simulate", "--solver", "nope"], ["--solver", "rk4"]),
    (["simulate", "--duration", "0"], ["--duration", "> 0"]),
    (["simulate", "--duration", "5", "--settle", "10"], ["--settle", "below"]),
    (["simulate", "--out", "{d}/afile"], ["afile", "not a folder"]),
    (["simulate", "--out", "/proc/jaxcool-x"], ["/proc/jaxcool-x", "cannot create"]),
    (["simulate", "--seed", "abc"], ["--seed", "abc"]),
    (["tune", "--config", "{d}/nope.toml"], ["nope.toml", "not found"]),
    (["tune", "--config", TUNE, "--iterations", "0"], ["--iterations", ">= 1"]),
    (["tune", "--config", TUNE, "--duration", "-1"], ["--duration", "> 0"]),
    (["tune", "--config", TUNE, "--out", "{d}/afile"], ["afile", "not a folder"]),
    (["tune", "--config", TUNE, "--out", "/proc/jaxcool-x"], ["cannot create"]),
    (["tune", "--config", "{d}/chain.toml", "--out", "{d}/chain-out"], ["optimizer.name"]),
    (["tune", "--config", TUNE, "--resume", "--out", "{d}/none"], ["--resume", "checkpoint"]),
    (["pareto", "--config", PARETO, "--iterations", "0"], ["--iterations"]),
    (["pareto", "--config", PARETO, "--out", "/proc/jaxcool-x"], ["cannot create"]),
    (["sweep", "--n", "0"], ["--n", ">= 1"]),
    (["sweep", "--n", "4", "--out", "{d}/afile"], ["afile", "not a folder"]),
    (["sweep", "--n", "4", "--out", "/proc/jaxcool-x"], ["cannot create"]),
    (["sweep", "--n", "4", "--solver", "nope"], ["--solver"]),
    (["reproduce", "nope"], ["nope", "fig3"]),
    (["reproduce", "test1", "--out", "/proc/jaxcool-x"], ["cannot create"]),
    (["reproduce", "test1", "--solver", "nope"], ["--solver"]),
]


@pytest.mark.parametrize("argv,words", BAD, ids=[" ".join(a[:3]) for a, _ in BAD])
def test_bad_input_exits_2_with_one_line(argv, words, bad, capsys):
    argv = [a.format(d=bad) for a in argv]
    try:
        rc = main(argv)
    except SystemExit as e:  # argparse
        rc = e.code
    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert rc == 2, err
    assert len(lines) == 1 and "Traceback" not in err, err
    for w in words:
        assert w in lines[0], (w, lines[0])
    # a refused run leaves no empty --out behind
    assert not (bad / "chain-out").exists() and not (bad / "none").exists()


def test_simulate_too_short_to_save_a_point_is_refused(tmp_path, capsys):
    """A run shorter than one saved point (save_every 20 x 5 ms = 0.1 s) is refused before it
    runs, in one line, with no --out left: it used to run, write empty trajectory files and fail
    in the power plot with numpy's 'a cannot be empty'."""
    out = tmp_path / "o"
    assert main(["simulate", "--duration", "0.05", "--settle", "0", "--no-progress",
                 "--out", str(out)]) == 2
    err = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
    assert len(err) == 1 and "saves no point" in err[0] and "--save-every 20" in err[0], err
    assert not out.exists()


@pytest.mark.parametrize("argv", [["simulate", "--gain", "K_e=-1"], ["sweep", "--seed", "abc"]])
def test_entry_point_one_line(argv, tmp_path):
    r = subprocess.run([sys.executable, "-m", "jaxcool.cli", *argv, "--out", str(tmp_path / "o")],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 2, r.stderr
    assert len(r.stderr.strip().splitlines()) == 1 and "Traceback" not in r.stderr


def test_help_is_plain_text(capsys):
    with pytest.raises(SystemExit):
        main(["--help"])
    out = capsys.readouterr().out
    assert "``" not in out and "--force" in out


def test_small_run_flags_parse():
    p = build_parser()
    a = p.parse_args(["tune", "--config", "x.toml", "--duration", "5", "--settle", "2"])
    assert (a.duration, a.settle, a.force, a.resume) == (5.0, 2.0, False, False)
    a = p.parse_args(["pareto", "--config", "x", "--iterations", "1", "--duration", "5"])
    assert (a.iterations, a.duration) == (1, 5.0)
    a = p.parse_args(["reproduce", "test2", "--duration", "5", "--solver", "rk4", "--no-progress"])
    assert (a.duration, a.solver, a.no_progress) == (5.0, "rk4", True)
    for cmd in (["simulate"], ["sweep"]):
        assert p.parse_args([*cmd, "--solver", "rk4", "--settle", "1"]).solver == "rk4"


def test_simulate_output_folder_policy(tmp_path, capsys):
    out = tmp_path / "run"
    argv = ["simulate", "--duration", "2", "--no-noise", "--no-progress", "--out", str(out)]
    assert main(argv) == 0
    printed = capsys.readouterr()
    assert "settling time moved from 150 s to 1 s" in printed.err  # the moved settle, announced
    assert "settled (t >= 1 s)" in printed.out and "whole run (0-2 s)" in printed.out
    assert "sound" in printed.out
    files = sorted(p.name for p in out.iterdir())
    assert {"metrics.json", "trajectory.npz", "config.toml", "temperatures.png",
            "actuators.png", "hydraulic_power.png", ".jaxcool-files"} <= set(files)
    before = (out / "metrics.json").stat().st_mtime_ns
    assert main(argv) == 2  # a second run into the same folder is refused, before computing
    err = capsys.readouterr().err
    assert "not empty" in err and "--force" in err and len(err.strip().splitlines()) == 1
    assert (out / "metrics.json").stat().st_mtime_ns == before
    (out / "mine.txt").write_text("user notes")
    (out / "stale.png").write_bytes(b"x")  # not jaxcool's: kept
    assert main([*argv, "--force"]) == 0
    assert (out / "mine.txt").read_text() == "user notes" and (out / "stale.png").exists()
    assert (out / "metrics.json").stat().st_mtime_ns != before
    assert not list(out.glob("*.jaxcool-tmp"))


def test_tune_refuses_a_finished_run_before_computing(tmp_path, capsys):
    out = tmp_path / "t"
    out.mkdir()
    (out / "history.csv").write_text("iteration\n0\n")
    assert main(["tune", "--config", TUNE, "--iterations", "1", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "--resume" in err and "--force" in err
    assert (out / "history.csv").read_text() == "iteration\n0\n"


def test_verdict_sound_saturated_failed():
    assert verdict({"outcome": 0}, 0.1) == ("sound", True)
    v, ok = verdict({"outcome": 0}, 1.0)
    assert ok and "saturated 100 % of samples" in v
    v, ok = verdict({"outcome": 1, "first_bad_sample": 200}, 0.0, 5e-3)
    assert not ok and "FAILED" in v and "sample 200" in v and "t = 1 s" in v
    # an untrusted run is not frozen: its verdict must not say so
    v, ok = verdict({"outcome": 3, "first_bad_sample": 200}, 0.0, 5e-3)
    assert not ok and v.startswith("UNTRUSTED") and "t = 1 s" in v and "frozen" not in v
    v, ok = verdict({"outcome": 2, "first_bad_sample": 3}, 0.0)
    assert not ok and "physical bounds" in v
    # a trusted run whose motoring power the step did not resolve says so and stays trusted
    v, ok = verdict({"outcome": 0, "motoring_resolved": False}, 0.1)
    assert ok and v.startswith("sound") and "p_motoring_W unresolved" in v


def _m(e, p):
    return {"s": {"eta_ess_K": e, "p_sys_W": p}}


def test_tune_summary_names_start_defaults_and_risk():
    s = {"tuned": ["K_e"], "controller": "backstepping", "plant": "hydraulic",
         "gradient": "forward", "iterations": 1, "best_run": 1, "start_label": "gains.starts[0]",
         "lambda": 0.5, "J": 1.0, "J_initial": 2.0, "metrics": _m(0.2, 170.0),
         "initial_metrics": _m(1.3, 174.0), "gains": {"K_e": 1e4},
         "default": {"J": 3.0, "metrics": _m(1.4, 175.0)},
         "robust": {"measure": "cvar", "samples": 16, "measure_text": "CVaR at alpha = 0.9"}}
    text = "\n".join(tune_lines(s))
    assert "gains.starts[0]" in text and "default gains" in text and "its start" in text
    assert "CVaR" in text and "16 Monte Carlo samples" in text


def test_tune_summary_shows_valve_travel_and_clips_when_present():
    """Valve travel and the fraction at a limit are printed for each gain set when the summary
    holds them, and a summary from before they were metrics still prints."""
    m = {"s": {"eta_ess_K": 0.2, "p_sys_W": 170.0, "valve_travel_f_per_s": 0.42,
               "saturation_fraction": 0.03}}
    s = {"tuned": ["K_e"], "controller": "backstepping", "plant": "hydraulic",
         "gradient": "forward", "iterations": 1, "best_run": 0, "J": 1.0, "J_initial": 2.0,
         "metrics": m, "initial_metrics": _m(1.3, 174.0), "gains": {"K_e": 1e4}}
    lines = tune_lines(s)
    tuned = next(x for x in lines if "tuned " in x and "|eta_ess|" in x)
    start = next(x for x in lines if "its start" in x)
    assert "fan valve 0.42 strokes/s" in tuned and "at a limit 3 %" in tuned
    assert "strokes" not in start


def test_sweep_summary_warns_on_few_samples():
    assert sweep_warning(8) and "unreliable" in sweep_warning(8)
    assert sweep_warning(500) is None
    stat = {"mean": 1, "p50": 1, "p95": 1, "p99": 1, "worst": 1, "worst_index": 0}
    summary = {"n_failed": 1, "eta_ess_K": stat, "spearman_eta_ess": {"C_e": 1.0}}
    text = "\n".join(sweep_lines(summary, ("eta_ess_K",), 8))
    assert "7 sound samples" in text and "N = 7" in text and "unreliable" in text


def test_list_prints_plain_text_without_notes_outside_the_repository(capsys):
    from jaxcool.cli import main as cli_main

    assert cli_main(["list"]) == 0
    out = capsys.readouterr().out
    for name in ("paper-test2", "hydraulic+valves", "bench", "backstepping", "pid"):
        assert name in out
    assert "`" not in out and "paper-audit" not in out and "notes §" not in out


def test_gains_file_runs_the_tuned_controller(tmp_path, capsys):
    """--gains FILE (a tuning run's best_gains.json) sets every tuned value and the controller;
    --gain overrides it; a mismatched --controller or a broken file exits 2 with one line."""
    import json

    f = tmp_path / "best_gains.json"
    f.write_text(json.dumps({"controller": "pid", "plant": "hydraulic",
                             "gains": {"K_P": 0.3, "K_I": 0.02, "K_D": 0.4, "tau_T": 1.5}}))
    out = tmp_path / "run"
    assert main(["simulate", "--gains", str(f), "--gain", "K_D=0.5", "--duration", "2",
                 "--no-progress", "--out", str(out)]) == 0
    cfg = (out / "config.toml").read_text()
    assert 'controller = "pid"' in cfg and "tau_T = 1.5" in cfg and "K_D = 0.5" in cfg
    capsys.readouterr()
    assert main(["simulate", "--gains", str(f), "--controller", "backstepping",
                 "--out", str(tmp_path / "b")]) == 2
    err = capsys.readouterr().err.strip()
    assert "holds gains of controller 'pid'" in err and len(err.splitlines()) == 1
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"gains": {"K_P": "big"}}))
    assert main(["simulate", "--gains", str(bad), "--out", str(tmp_path / "c")]) == 2
    assert "gains.K_P" in capsys.readouterr().err
    assert main(["simulate", "--gains", str(tmp_path / "none.json"),
                 "--out", str(tmp_path / "d")]) == 2
    assert "file not found" in capsys.readouterr().err


def test_sweep_takes_a_gains_file(tmp_path):
    import json
    import tomllib

    f = tmp_path / "best_gains.json"
    f.write_text(json.dumps({"controller": "backstepping", "gains": {"K_e": 7000.0, "tau_T": 1.0}}))
    out = tmp_path / "sw"
    # --no-bound: the gains file is what is tested, not the open-valve twin (its own compile)
    assert main(["sweep", "--gains", str(f), "--n", "2", "--duration", "1", "--no-plots",
                 "--no-progress", "--no-bound", "--out", str(out)]) == 0  # fmt: skip
    cfg = tomllib.loads((out / "config.toml").read_text())
    assert cfg["controller"] == "backstepping"
    assert cfg["gains"]["K_e"] == 7000.0 and cfg["gains"]["tau_T"] == 1.0



def test_compile_cache_folder_follows_the_environment(monkeypatch, tmp_path):
    """jax's JAX_COMPILATION_CACHE_DIR wins; else JAXCOOL_CACHE_DIR, where empty or "off"
    turns the cache off; else the user's cache folder."""
    from jaxcool.cli import CACHE_DIR_DEFAULT, compile_cache_dir

    monkeypatch.delenv("JAX_COMPILATION_CACHE_DIR", raising=False)
    monkeypatch.delenv("JAXCOOL_CACHE_DIR", raising=False)
    assert compile_cache_dir() == str(CACHE_DIR_DEFAULT)
    for off in ("", "off", "OFF", "0"):
        monkeypatch.setenv("JAXCOOL_CACHE_DIR", off)
        assert compile_cache_dir() is None
    monkeypatch.setenv("JAXCOOL_CACHE_DIR", str(tmp_path / "mine"))
    assert compile_cache_dir() == str(tmp_path / "mine")
    monkeypatch.setenv("JAX_COMPILATION_CACHE_DIR", str(tmp_path / "jax"))
    assert compile_cache_dir() == str(tmp_path / "jax")


def test_prune_cache_keeps_the_newest_entries_within_the_limit(tmp_path):
    import os

    from jaxcool.cli import prune_cache

    for i in range(5):  # entries of 100 bytes, written one second apart: 0 is the oldest
        f = tmp_path / f"e{i}"
        f.write_bytes(b"x" * 100)
        os.utime(f, (1000 + i, 1000 + i))
    prune_cache(str(tmp_path), max_bytes=250)
    assert sorted(f.name for f in tmp_path.iterdir()) == ["e3", "e4"]
    prune_cache(str(tmp_path), max_bytes=250)  # already within the limit: nothing goes
    assert len(list(tmp_path.iterdir())) == 2
    prune_cache(str(tmp_path / "missing"))  # no folder yet: nothing to do, no error
