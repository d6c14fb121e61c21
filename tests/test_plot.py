import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

import bpm_jax as bpm  # noqa: E402


def bench(**kw):
    base = dict(segments=(1.0, 1.0), rss_position=1 / 6, eta_pi=0.2, epsilon=0.1, weight=2.45e-3, clearance=1e-2)
    base.update(kw)
    return bpm.Params(**base)


def test_step_response_and_well_path_figures_draw_the_data():
    tr = bpm.simulate(bench(), bpm.rss_step(1.0, (2e-2, 1e-2)), 6.0, 25)
    fig = bpm.plot.step_response(tr, planes=(0, 1), label="a")
    assert isinstance(fig, matplotlib.figure.Figure) and len(fig.axes) == 3
    np.testing.assert_allclose(fig.axes[0].lines[0].get_ydata(), np.asarray(tr.hole_inclination))
    # overlay into the same axes
    assert bpm.plot.step_response(tr, ax=fig.axes, label="b") is fig and len(fig.axes[0].lines) == 6
    with pytest.raises(ValueError, match="needs 3 Axes"):
        bpm.plot.step_response(tr, ax=fig.axes[:2])
    path = bpm.well_path(tr, bpm.Scales(3.66, 1.61e6))
    fig2 = bpm.plot.well_path(path, label="sim")
    assert len(fig2.axes) == 3
    np.testing.assert_allclose(fig2.axes[1].lines[0].get_ydata(), np.asarray(path.north))
    plt.close("all")


def test_stability_map_draws_metric_and_boundaries():
    e, R = np.array([0.15, 0.3, 0.5]), np.array([0.0, 1e-2])
    r = bpm.sweep(bench(weight=0.0), bpm.rss_step(1.0, (2e-2, 0.0)), 8.0, 25, grid={"eta_pi": e, "clearance": R})
    b = {"ideal": 0.1468, "free": float("nan"), "steady": (R, np.array([0.1468, 0.14]))}
    fig = bpm.plot.stability_map(r, boundaries=b)
    ax = fig.axes[0]
    mesh = ax.collections[0]
    np.testing.assert_allclose(np.asarray(mesh.get_array()).reshape(2, 3), r.growth_rate.T)
    labels = [t.get_text() for t in ax.get_legend().get_texts()]
    assert labels[0].startswith("ideal") and "no onset" in labels[1] and labels[2] == "steady"
    # the transposed grid gives the same picture
    rt = bpm.sweep(bench(weight=0.0), bpm.rss_step(1.0, (2e-2, 0.0)), 8.0, 25, grid={"clearance": R, "eta_pi": e})
    mt = bpm.plot.stability_map(rt).axes[0].collections[0]
    np.testing.assert_allclose(np.asarray(mt.get_array()), np.asarray(mesh.get_array()), rtol=1e-9)
    with pytest.raises(ValueError, match="2-D grid"):
        bpm.plot.stability_map(bpm.sweep([bench()], bpm.rss_step(1.0, (2e-2, 0.0)), 8.0, 25))
    plt.close("all")


def test_lateral_deviation_and_spiral_of_a_known_helix():
    # Θ0 = κ̄ξ + a(cos ωξ, sin ωξ): the hole axis circles its mean path with radius a/ω
    from types import SimpleNamespace

    xi = np.linspace(0.0, 40.0, 8001)
    a, w, kbar = 2e-3, 4.5, np.array([0.01, -0.004])
    d = kbar[None, :] * xi[:, None] + a * np.stack([np.cos(w * xi), np.sin(w * xi)], axis=1)
    tr = SimpleNamespace(xi=xi, hole_direction=d)
    x, dev = bpm.plot.lateral_deviation(tr, start=10.0)
    r = np.linalg.norm(dev, axis=1)
    np.testing.assert_allclose(r, a / w, rtol=1e-3)
    assert x[0] >= 10.0 and x[-1] == 40.0
    sc = bpm.Scales.from_stiffness(3.66, 7.2e6)
    fig = bpm.plot.spiral(tr, start=10.0, scales=sc)
    line = fig.axes[1].get_lines()[0]
    np.testing.assert_allclose(np.hypot(line.get_xdata(), line.get_ydata()), a / w * 3.66e3, rtol=1e-3)  # mm
    plt.close(fig)
    with pytest.raises(ValueError, match="fewer than 4"):
        bpm.plot.lateral_deviation(tr, start=39.9999)


def test_onset_curve_figure_draws_the_curves_in_degrees():
    walks = np.radians([-20.0, 0.0, 20.0])
    c = bpm.onset_curve(bench(weight=0.0), "walk", walks)
    fig = bpm.plot.onset_curve([c, c._replace(parameter="flip")], labels=["walk", "flip"])
    assert len(fig.axes) == 2
    np.testing.assert_allclose(fig.axes[0].lines[0].get_xdata(), [-20.0, 0.0, 20.0])
    np.testing.assert_allclose(fig.axes[0].lines[0].get_ydata(), c.eta_pi)
    np.testing.assert_allclose(fig.axes[1].lines[0].get_ydata(), c.pitch)
    assert bpm.plot.onset_curve(c, pitch=False).axes[0].get_ylabel().startswith("onset")
    with pytest.raises(ValueError, match="at least one"):
        bpm.plot.onset_curve([])
    plt.close("all")
