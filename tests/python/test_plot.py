"""Figures: the labelling timeline and the 3-D path, from the API and from `keypose plot`."""

from __future__ import annotations

import numpy as np
import pytest

import keypose
from keypose import cli
from keypose.plotting import plot_demo, plot_path_3d, save_figure
from keypose.sim.synthetic import make_synthetic_demo, write_synthetic_dataset


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    return write_synthetic_dataset(
        tmp_path_factory.mktemp("plot") / "demos.hdf5", n_demos=2, seed=9, kinds=("regrasp", "hold_end")
    )


def test_plot_demo_draws_every_layer(tmp_path):
    import matplotlib

    demo = make_synthetic_demo(np.random.default_rng(3), kind="regrasp")
    config = keypose.preset("square")
    labels = keypose.label_arrays([demo], config=config).demos[0]
    figure = plot_demo(labels, config)
    assert matplotlib.get_backend().lower() in ("agg", "module://matplotlib_inline.backend_inline")
    axes = figure.axes
    assert any(ax.name == "3d" for ax in axes)
    texts = [t.get_text() for ax in axes for t in ax.texts]
    assert any(t.endswith(": grasp") for t in texts) and any(t.endswith(": release") for t in texts)
    assert "notes: extra closing" in " ".join(t.get_text() for t in figure.texts)
    # The detach rule's evidence: the onset speed on its own axis, with the threshold.
    speed_axes = [ax for ax in axes if ax.get_ylabel() == "onset speed (m/s)"]
    assert len(speed_axes) == 1
    np.testing.assert_array_equal(speed_axes[0].lines[0].get_ydata(), labels["onset_speed"])
    assert speed_axes[0].lines[1].get_ydata()[0] == config.onset_speed
    path = save_figure(figure, tmp_path / "figures" / "timeline.png")
    assert path.stat().st_size > 20_000
    assert not list(path.parent.glob(".*tmp*"))  # the temporary file was renamed
    import matplotlib.image

    height, width = matplotlib.image.imread(path).shape[:2]
    assert width > 1200 and height > 800


def test_plot_path_alone_and_unlabelled_demo_errors():
    demo = make_synthetic_demo(np.random.default_rng(4), kind="pick_place")
    labels = keypose.label_arrays([demo]).demos[0]
    ax = plot_path_3d(labels)
    assert len(ax.collections) == 1 + len(labels.events)  # the path, a dot per keypose
    broken = keypose.label_arrays([{k: demo[k][:0] for k in ("eef_pos", "eef_quat", "gripper_qpos")}]).demos[0]
    with pytest.raises(
        keypose.KeyposeError,
        match="nothing to plot: the demo was not labelled "
        r"\(empty demo",
    ):
        plot_demo(broken)


def test_plot_of_reference_mode_shows_only_its_keyposes():
    """The authors' labeller makes keyposes of grasps and releases only and has no onset
    speed: the path shows those keyposes, the timeline no speed axis."""
    demo = make_synthetic_demo(np.random.default_rng(4), kind="pick_place")
    config = keypose.preset("square", rules="authors")
    labels = keypose.label_arrays([demo], config=config).demos[0]
    assert len(labels.events) > len(labels.keyposes) == 2
    figure = plot_demo(labels, config)
    path = next(ax for ax in figure.axes if ax.name == "3d")
    assert len(path.collections) == 1 + 2
    assert not [ax for ax in figure.axes if ax.get_ylabel() == "onset speed (m/s)"]


def test_cli_plot(dataset, tmp_path, capsys):
    out = tmp_path / "fig.png"
    assert cli.main(["plot", str(dataset), "--demo", "1", "-o", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "demo_1: flagged" in printed and f"wrote {out}" in printed
    assert out.stat().st_size > 20_000
    svg = tmp_path / "fig.svg"
    assert (
        cli.main(["plot", str(dataset), "--demo", "demo_0", "--no-3d", "--set", "matching=ordinal", "-o", str(svg)])
        == 0
    )
    assert svg.read_text().lstrip().startswith("<?xml")
    assert cli.main(["plot", str(dataset), "--demo", "7", "-o", str(out)]) == 2
    assert "no demo 'demo_7'" in capsys.readouterr().err


def test_cli_demo_synthetic_prints_summary_and_writes_the_figure(tmp_path, capsys):
    out = tmp_path / "demo"
    assert cli.main(["demo", "--synthetic", "-n", "4", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "labelled 4 demos" in printed
    assert "ordinal matching (as the authors pair events) labels 1 of 4 demos differently: demo_3" in printed
    assert (out / "labels.hdf5").exists()
    assert (out / "timeline_demo_3.png").stat().st_size > 20_000  # the demo with a re-grasp
    assert cli.main(["demo", "--synthetic", "-n", "4", "--out", str(out), "--plot-demo", "1"]) == 0
    assert "reusing" in capsys.readouterr().out
    assert (out / "timeline_demo_1.png").exists()


def test_unknown_figure_format_is_a_clear_error(tmp_path):
    import matplotlib.pyplot as plt

    figure = plt.figure()
    with pytest.raises(keypose.KeyposeError, match=r"cannot write a \.unknown figure; use one of"):
        save_figure(figure, tmp_path / "figure.unknown")
    assert not list(tmp_path.iterdir())
