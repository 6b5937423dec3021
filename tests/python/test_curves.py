"""Learning curves: training records joined with episode logs on the weights' sha256."""

from __future__ import annotations

import json

import pytest

from keypose import cli


def write_run(root, seconds_per_epoch=36.0):
    (root / "policy").mkdir(parents=True)
    (root / "eval").mkdir()
    record = {
        "kind": "dp",
        "train_config": {"seed": 3, "keep_epochs": [10, 20], "precision": "bf16", "obs_norm": "floor"},
        "machine": {"torch_threads": 2, "cpu": "test", "simd": "avx2"},
        "weights": {"sq.e0010.kpw": "a" * 64, "sq.e0020.kpw": "b" * 64, "sq.kpw": "b" * 64},
        "history": [
            {"epoch": e, "step": 100 * e, "seconds": seconds_per_epoch * e, "valid_loss": 1.0 / e} for e in range(1, 21)
        ],
    }
    (root / "policy" / "sq.json").write_text(json.dumps(record))

    def rows(sha, successes, robot="Panda"):
        return "".join(
            json.dumps(
                {
                    "task": "square",
                    "robot": robot,
                    "method": "dp",
                    "seed": 0,
                    "episode": i,
                    "success": s,
                    "policy_sha256": sha,
                }
            )
            + "\n"
            for i, s in enumerate(successes)
        )

    (root / "eval" / "a.jsonl").write_text(rows("a" * 64, [True, False, False, False]))
    (root / "eval" / "b.jsonl").write_text(rows("b" * 64, [True, True, False, True]))
    (root / "eval" / "other.jsonl").write_text(rows("c" * 64, [True] * 4))  # weights of another run
    (root / "eval" / "ur5e.jsonl").write_text(rows("b" * 64, [False, True], robot="UR5e"))


def test_curves_join_records_and_logs_on_hashes(tmp_path, capsys):
    write_run(tmp_path)
    assert cli.main(["experiment", "curves", str(tmp_path)]) == 0
    curves = json.loads((tmp_path / "curves.json").read_text())
    assert [(c["robot"], c["method"], c["seed"]) for c in curves] == [("Panda", "dp", 3), ("UR5e", "dp", 3)]
    panda = curves[0]["points"]
    assert [p["epoch"] for p in panda] == [10, 20] and [p["step"] for p in panda] == [1000, 2000]
    assert [p["success"] for p in panda] == [0.25, 0.75] and [p["episodes"] for p in panda] == [4, 4]
    assert panda[0]["cpu_hours"] == pytest.approx(36.0 * 10 * 2 / 3600)  # 2 threads for 360 s
    assert curves[1]["points"] == [{**panda[1], "success": 0.5, "episodes": 2}]
    assert (tmp_path / "curves.png").stat().st_size > 1000
    table = (tmp_path / "curves.md").read_text()
    assert "| square | Panda | DP | 3 | 10 | 1,000 | 0.20 | 0.1000 | 1 / 4 |" in table
    assert "1.0k: 25 %" in capsys.readouterr().out


def test_curves_need_records_and_logs(tmp_path, capsys):
    assert cli.main(["experiment", "curves", str(tmp_path)]) != 0
    assert "policy/*.json" in capsys.readouterr().err
    write_run(tmp_path)
    for log in (tmp_path / "eval").glob("*.jsonl"):
        if log.name != "other.jsonl":
            log.unlink()
    assert cli.main(["experiment", "curves", str(tmp_path)]) != 0
    assert "no episode log ran a kept checkpoint" in capsys.readouterr().err


def test_grasp_summary_medians_by_outcome():
    from keypose.transfer.report import grasp_summary

    def row(outcome, step, offset, angle, lift):
        facts = {
            "close_step": step,
            "close_offset": offset,
            "close_angle_deg": angle,
            "lift_step": lift,
            "max_abs_obs": 1.0,
        }
        return {"outcome": outcome, "grasp": facts}

    rows = [
        row("success", 50, 0.01, 2.0, 60),
        row("not lifted", 40, 0.05, 40.0, None),
        row("not lifted", None, None, None, None),
        row("not lifted", 45, 0.03, 20.0, None),
    ]
    g = grasp_summary(rows)
    assert g["closed"] == 0.75 and g["close_offset"] == 0.03 and g["close_angle_deg"] == 20.0
    assert g["lift_step"] == 60 and g["by_outcome"]["not lifted"]["close_angle_deg"] == 30.0
    assert g["by_outcome"]["lifted, not placed"]["episodes"] == 0
    assert grasp_summary([{"outcome": "success"}]) == {}  # logs written before the probe
