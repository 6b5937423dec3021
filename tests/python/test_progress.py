"""Progress: bars on a terminal, one line per stage in a log."""

from __future__ import annotations

import subprocess
import sys

from keypose.progress import StageLine, iterate, progress


def test_a_log_gets_one_line_per_stage(capsys):
    bar = progress(5, desc="labelling", unit="demo")  # stderr is captured: not a terminal
    assert isinstance(bar, StageLine)
    for _ in range(5):
        bar.update(1)
    bar.set_postfix(loss="0.25")
    bar.close()
    bar.close()  # closing twice prints once
    assert list(iterate(range(3), desc="assess", unit="demo")) == [0, 1, 2]
    with progress(2, desc="quiet", enabled=False) as silent:
        silent.update(2)
    lines = capsys.readouterr().err.splitlines()
    assert len(lines) == 2
    assert lines[0].startswith("labelling: 5/5 demo in ") and lines[0].endswith("s (loss=0.25)")
    assert lines[1].startswith("assess: 3/3 demo in ")


def test_the_label_command_logs_no_bar_frames(tmp_path):
    """`keypose label` with its output redirected: no carriage-return redraws in the log."""
    from keypose.sim.synthetic import write_synthetic_dataset

    data = write_synthetic_dataset(tmp_path / "d.hdf5", n_demos=3, seed=1, kinds=("pick_place",))
    run = subprocess.run(
        [sys.executable, "-m", "keypose.cli", "label", str(data), "--task", "can", "-o", str(tmp_path / "l.hdf5")],
        capture_output=True,
        text=True,
    )
    assert run.returncode == 0, run.stderr
    assert "\r" not in run.stderr
    assert [line.split(":")[0] for line in run.stderr.splitlines()] == ["reading", "labelling"]
