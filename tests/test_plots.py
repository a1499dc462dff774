"""Plots a control engineer reads at a glance: limits and the settling time as lines, a mean
of the power with P_sys, legends outside the data, one colour per run, useful at 1 iteration."""

import numpy as np
import pytest

import jaxcool.io.plots as plots
import jaxcool.io.plots_paper as plots_paper
import jaxcool.io.plots_tuning as plots_tuning


@pytest.fixture
def figures(monkeypatch):
    """Capture each figure before it is written (the plotters close them)."""
    got = {}

    def grab(module):
        orig = module.save_png

        def save(fig, path, *a, **k):
            fig.canvas.draw()
            got[path.name] = fig
            return orig(fig, path, *a, **k)

        monkeypatch.setattr(module, "save_png", save)

    for m in (plots, plots_paper, plots_tuning):
        grab(m)
    return got


def _outside(ax, legend):
    a, lg = ax.get_window_extent(), legend.get_window_extent()
    return lg.x0 >= a.x1 - 1 or lg.y0 >= a.y1 - 1 or lg.y1 <= a.y0 + 1


def _run_arrays(n=4001):  # 0.05 s apart: a 5 s mean spans 100 points
    t = np.linspace(0, 200, n)
    z = np.zeros(n)
    return {"t_s": t, "T_e_K": 322 + np.sin(t / 20), "T_r_K": 315 + z, "T_ed_K": 322 + z,
            "omega_p_rad_s": 40 + z, "omega_f_rad_s": 150 + 50 * np.tanh(t / 50), "X_p": 0.1 + z,
            "X_f": np.clip(t / 100, 0, 1)}


def test_run_plots_show_limits_settle_and_mean_power(tmp_path, figures):
    arr = _run_arrays()
    power = 200 + 500 * np.random.default_rng(0).standard_normal(arr["t_s"].size)
    lim = {"X_min": 0.0, "X_max": 1.0, "omega_p_max": 150.0, "omega_f_max": 200.0,
           "omega_po": 40.0}
    paths = plots.plot_run(arr, power, tmp_path, "t", settle=50.0, limits=lim, p_sys=201.0)
    assert all(p.stat().st_size > 5000 for p in paths) and len(paths) == 3
    act = figures["actuators.png"].axes
    gids = [[ln.get_gid() for ln in ax.get_lines()] for ax in act]
    assert gids[0].count("limit") == 3 and gids[1].count("limit") == 2
    assert all("settle" in g for g in gids)
    pw = figures["hydraulic_power.png"].axes[0]
    assert any(ln.get_gid() == "p_sys" for ln in pw.get_lines())
    mean = [ln for ln in pw.get_lines() if "mean" in str(ln.get_label())][0]
    assert np.std(mean.get_ydata()) < 0.3 * np.std(power)  # the mean is readable
    for name in ("temperatures.png", "actuators.png", "hydraulic_power.png"):
        for ax in figures[name].axes:
            assert _outside(ax, ax.get_legend())


def test_cost_history_useful_after_one_iteration(tmp_path, figures):
    rows = [{"iteration": 0, "run": r, "start": r, "lambda": 0.5, "J": 1.0 + r, "accepted": True,
             "p_sys_W": 170.0, "eta_ess_K": 1.0} for r in range(2)]
    plots_tuning.plot_cost_history(rows, tmp_path / "cost_history.png")
    ax = figures["cost_history.png"].axes[0]
    assert all(ln.get_marker() not in (None, "None", "") for ln in ax.get_lines())
    assert _outside(ax, ax.get_legend())


def test_front_labels_do_not_overprint(tmp_path, figures):
    rows = [{"controller": "pid", "kind": "tuned", "lambda": lam, "eta_ess_K": 0.2,
             "p_sys_W": 170.0} for lam in (0.1, 0.5, 1.0)]
    plots_tuning.plot_front(rows, tmp_path / "front.png", "s")
    ax = figures["front.png"].axes[0]
    boxes = [t.get_window_extent() for t in ax.texts]
    assert len(boxes) == 3 and len({(round(b.y0), round(b.x0)) for b in boxes}) == 3
    assert _outside(ax, ax.get_legend())


def test_study_plot_one_colour_per_run(tmp_path, figures):
    a = _run_arrays()
    run = {"t": a["t_s"], "T_e": a["T_e_K"], "T_r": a["T_r_K"], "T_ed": a["T_ed_K"],
           "omega_p": a["omega_p_rad_s"], "omega_f": a["omega_f_rad_s"], "settle": 50.0}
    plots_paper.plot_study({"pid": run, "pwm": dict(run)}, tmp_path / "fig5.png", "t")
    fig = figures["fig5.png"]
    for ax in fig.axes:
        by = {}
        for ln in ax.get_lines():
            lab = str(ln.get_label())
            for name in ("pid", "pwm"):
                if lab.endswith(name):
                    by.setdefault(name, set()).add(ln.get_color())
        assert by["pid"] != by["pwm"] and all(len(c) == 1 for c in by.values())
    assert fig.legends and not any(ax.get_legend() for ax in fig.axes)
