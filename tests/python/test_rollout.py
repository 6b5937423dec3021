"""The closed loop: the 10-D to 7-D action conversion against the scripted demos' own actions,
evaluation seeds, and short episodes of every method in robosuite with tiny trained networks."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

import keypose
from keypose import KeyposeError, reach
from keypose.layout import EEF_QUAT
from keypose.policy import Policy, PolicyConfig, load_policy_dataset
from keypose.policy.export import export_checkpoint
from keypose.policy.training import PolicyTrainConfig, train_policy
from keypose.predictor import Predictor
from keypose.predictor.export import export_predictor_checkpoint
from keypose.predictor.model import PredictorConfig
from keypose.predictor.training import TrainConfig, model_from_checkpoint, train_predictor
from keypose.robomimic import RobomimicDataset
from keypose.sim import env as simenv
from keypose.sim.generate import generate
from keypose.transfer.rollout import (
    HOME_ANGLE_TOLERANCE,
    HOME_POSITION_TOLERANCE,
    Planner,
    action_to_env,
    canonical_quaternion,
    copy_objects,
    drive_home,
    episode_seed,
    home_pose,
    obs_vector,
    quaternion_reference,
    run_episode,
)


@pytest.fixture(scope="module")
def can(tmp_path_factory):
    """Two scripted Can demos, their labels and tiny networks trained on them."""
    torch.set_num_threads(1)
    root = tmp_path_factory.mktemp("rollout")
    data = root / "can.hdf5"
    generate("can", 2, seed=5, out=data, workers=1, progress=False, valid_fraction=0.5)
    labels = keypose.write_labels(keypose.label(data, task="can", progress=False), root / "labels.hdf5")
    policies = {}
    pdata = load_policy_dataset(labels)
    for kind in ("dp", "kp"):
        state = train_policy(
            pdata,
            root / f"{kind}.ckpt",
            model_config=PolicyConfig(kind=kind, n_layer=1, n_emb=16, n_head=2),
            train_config=PolicyTrainConfig(epochs=1, batch_size=64, warmup_steps=1, device="cpu"),
            progress=False,
            log=lambda m: None,
        )
        policies[kind] = Policy(export_checkpoint(state, root / f"{kind}.kpw"))
    state = train_predictor(
        labels,
        root / "pred.ckpt",
        model_config=PredictorConfig(embed_dim=16, hidden_dim=32, num_blocks=1, fourier_dim=8),
        train_config=TrainConfig(
            steps=5, batch_size=32, warmup_steps=1, eval_every=5, checkpoint_every=5, device="cpu"
        ),
        progress=False,
        log=lambda m: None,
    )
    export_predictor_checkpoint(model_from_checkpoint(state), state, root / "pred.kpw")
    panda = reach.build(
        "Panda",
        "can",
        resolution=0.1,
        orientation_steps=3,
        samples=100_000,
        ik_rounds=1,
        progress=False,
        cache_dir=str(root / "cache"),
    )
    return {"data": data, "policies": policies, "predictor": Predictor(root / "pred.kpw"), "map": panda}


def test_action_conversion_reproduces_the_demos_actions(can):
    with RobomimicDataset(can["data"]) as ds:
        a10 = ds.read_key("demo_0", "actions_abs10", 10)
        a7 = ds.read_key("demo_0", "actions", 7)
    got = action_to_env(a10)
    np.testing.assert_allclose(got[:, :3], a7[:, :3])
    np.testing.assert_allclose(got[:, 6], a7[:, 6])
    angle = (Rotation.from_rotvec(got[:, 3:6]).inv() * Rotation.from_rotvec(a7[:, 3:6])).magnitude()
    assert angle.max() < 1e-9
    assert action_to_env(a10[:3][None]).shape == (1, 3, 7)
    with pytest.raises(ValueError, match="10 columns"):
        action_to_env(np.zeros((2, 7)))


def test_episode_seeds_are_shared_and_new():
    assert episode_seed(0, 3) == episode_seed(0, 3) != episode_seed(0, 4) != episode_seed(1, 3)
    from keypose.sim.episode import attempt_seeds

    demo_seeds = {attempt_seeds(0, a)[0] for a in range(2000)}
    assert not demo_seeds & {episode_seed(0, e) for e in range(2000)}


@pytest.mark.parametrize("method", ["dp", "kp", "kp+reach", "kp+reach+project"])
def test_short_episodes_run_every_method(can, method):
    env = simenv.make_env("can")
    policy = can["policies"]["dp" if method == "dp" else "kp"]
    planner = Planner(method, policy, can["predictor"], can["map"])
    result = run_episode(env, planner, task="can", robot="Panda", seed=0, episode=1, max_steps=17)
    assert result.steps == 17 and result.plans == 3 and not result.success
    assert result.seconds.policy > 0 and result.seconds.simulation > 0
    if method.startswith("kp+reach"):
        assert 0.0 <= result.acceptance <= 1.0 and 0.0 <= result.fallback_rate <= 1.0
        assert result.seconds.filter > 0
    else:
        assert result.acceptance is None
    # The same episode again ends in the same state: seeds decide everything.
    first = obs_vector(simenv.observe(env))
    again = run_episode(env, planner, task="can", robot="Panda", seed=0, episode=1, max_steps=17)
    np.testing.assert_array_equal(obs_vector(simenv.observe(env)), first)
    assert again.env_seed == result.env_seed


def test_hand_quaternions_reach_the_networks_on_the_training_side(can):
    policy = can["policies"]["dp"]
    reference = quaternion_reference(policy)
    with RobomimicDataset(can["data"]) as ds:
        train = ds.read_key("demo_0", "obs/robot0_eef_quat", 4)
    assert EEF_QUAT == slice(17, 21)
    assert np.all(train @ reference > 0.9)  # the demos' own quaternions are on its side
    obs = np.arange(23, dtype=float)
    obs[EEF_QUAT] = -train[0]
    flipped = canonical_quaternion(obs, reference)
    np.testing.assert_array_equal(flipped[EEF_QUAT], train[0])
    np.testing.assert_array_equal(np.delete(flipped, np.r_[17:21]), np.delete(obs, np.r_[17:21]))
    assert obs[17] == -train[0][0]  # the input is not modified
    same = obs.copy()
    same[EEF_QUAT] = train[0]
    assert canonical_quaternion(same, reference) is same


def test_another_arm_starts_where_the_panda_starts(can):
    """UR5e's reset pose is 12 cm from the Panda's (and its hand quaternion has the other
    sign); homing brings its grip site to the Panda's start pose of the same episode."""
    panda, ur5e = simenv.make_env("can", "Panda"), simenv.make_env("can", "UR5e")
    target_pos, target_quat = home_pose(panda, episode_seed(0, 2))
    simenv.reset(ur5e, episode_seed(0, 2))
    before = np.asarray(simenv.observe(ur5e)["robot0_eef_pos"])
    # robosuite places the objects differently for a 6-joint arm from the same seed ...
    assert np.linalg.norm(simenv.observe(ur5e)["object"][7:10] - simenv.observe(panda)["object"][7:10]) > 0.01
    copy_objects(panda, ur5e)  # ... so they are copied from the Panda's reset
    assert np.linalg.norm(before - target_pos) > 0.05
    steps = drive_home(ur5e, target_pos, target_quat)
    obs = simenv.observe(ur5e)
    assert 0 < steps < 60
    assert np.linalg.norm(obs["robot0_eef_pos"] - target_pos) <= HOME_POSITION_TOLERANCE
    angle = (Rotation.from_quat(obs["robot0_eef_quat_site"]) * Rotation.from_quat(target_quat).inv()).magnitude()
    assert angle <= HOME_ANGLE_TOLERANCE
    # The object was not touched: it is where the Panda's reset put it.
    np.testing.assert_allclose(obs["object"][7:10], simenv.observe(panda)["object"][7:10], atol=1e-3)
    result = run_episode(
        ur5e,
        Planner("dp", can["policies"]["dp"]),
        task="can",
        robot="UR5e",
        seed=0,
        episode=2,
        max_steps=9,
        home_env=panda,
    )
    assert result.homing_steps == steps and result.steps == 9


def test_planner_checks(can):
    with pytest.raises(KeyposeError, match="needs a KP policy"):
        Planner("kp", can["policies"]["dp"], can["predictor"])
    with pytest.raises(KeyposeError, match="needs the target robot's reachability map"):
        Planner("kp+reach", can["policies"]["kp"], can["predictor"])
    with pytest.raises(KeyposeError, match="method must be one of"):
        Planner("bc", can["policies"]["kp"])


def test_eval_command_logs_caches_and_resumes(can, tmp_path, capsys):
    from keypose import cli

    out = tmp_path / "episodes.jsonl"
    base = [
        "eval",
        "--task",
        "can",
        "--robot",
        "Panda",
        "--method",
        "kp",
        "--policy",
        str(can["policies"]["kp"].path),
        "--predictor",
        str(can["predictor"].path),
        "--max-steps",
        "9",
        "-o",
        str(out),
        "--quiet",
    ]
    args = base + ["--episodes", "2", "--workers", "2", "--summary", str(tmp_path / "summary.json")]
    assert cli.main(args) == 0
    rows = [json.loads(line) for line in out.read_text().splitlines()]
    assert sorted(r["episode"] for r in rows) == [0, 1] and all(r["steps"] == 9 for r in rows)
    assert "can Panda kp: success 0.000 over 2 episodes" in capsys.readouterr().out
    # A longer run reuses the two logged episodes and adds one (in this process).
    assert cli.main(base + ["--episodes", "3"]) == 0
    rows = [json.loads(line) for line in out.read_text().splitlines()]
    assert sorted(r["episode"] for r in rows) == [0, 1, 2]
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["episodes"] == 2 and summary["spec"]["method"] == "kp"
    # Another evaluation's log is not mixed in.
    other = args.copy()
    other[other.index("kp")] = "dp"
    other[other.index(str(can["policies"]["kp"].path))] = str(can["policies"]["dp"].path)
    assert cli.main(other) == 2
    assert "belongs to another evaluation" in capsys.readouterr().err
    # Episodes record their sampler, and a log of one sampler is not continued with another.
    assert all(r["sampler"] == "ddim" and r["denoise_steps"] == 10 for r in rows)
    assert cli.main(base + ["--episodes", "3", "--sampler", "ddpm", "--denoise-steps", "100"]) == 2
    assert "ddim 10 steps" in capsys.readouterr().err
    # Every episode names the weights it ran; a log is not continued with other weights.
    import hashlib
    import shutil

    assert {r["policy_sha256"] for r in rows} == {hashlib.sha256(can["policies"]["kp"].path.read_bytes()).hexdigest()}
    assert {r["predictor_sha256"] for r in rows} == {hashlib.sha256(can["predictor"].path.read_bytes()).hexdigest()}
    assert all(r["grasp"]["max_abs_obs"] > 0 for r in rows)
    retrained = tmp_path / "retrained.kpw"
    shutil.copy(can["policies"]["kp"].path, retrained)
    with open(retrained, "ab") as f:
        f.write(b"\0")  # other bytes, same header: the hash alone tells them apart
    swapped = base.copy()
    swapped[swapped.index(str(can["policies"]["kp"].path))] = str(retrained)
    assert cli.main(swapped + ["--episodes", "4"]) == 2
    assert "policy_sha256 differ" in capsys.readouterr().err


def test_event_poses_are_the_site_poses_at_the_ground_truth_events(can):
    import h5py

    pos, quat = reach.event_poses(can["data"])
    with h5py.File(can["data"], "r") as f:
        expected_p, expected_q = [], []
        for name in sorted(f["data"], key=lambda n: int(n.split("_")[1])):
            demo = f["data"][name]
            frames = sorted({int(t) for k, v in demo.attrs.items() if k.startswith("gt_") for t in np.atleast_1d(v)})
            expected_p.append(demo["obs/robot0_eef_pos"][()][frames])
            expected_q.append(demo["obs/robot0_eef_quat_site"][()][frames])
    np.testing.assert_array_equal(pos, np.concatenate(expected_p))
    np.testing.assert_array_equal(quat, np.concatenate(expected_q))
    assert len(pos) >= 8  # grasp, detach, release, land of two demos
    # The Panda's own keyposes: the exact rule calls (nearly) all of them reachable.
    assert can["map"].query(pos, quat)[0].mean() >= 0.75


def test_filmstrip_renders_the_evaluated_episode(can, tmp_path, capsys):
    from keypose import cli

    png = tmp_path / "strip.png"
    base = [
        "eval",
        "--task",
        "can",
        "--robot",
        "Panda",
        "--method",
        "dp",
        "--policy",
        str(can["policies"]["dp"].path),
        "--max-steps",
        "5",
    ]
    assert cli.main(base + ["--filmstrip", str(png), "--quiet"]) == 0
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "can Panda dp episode 0: not lifted after 5 steps" in capsys.readouterr().out
    # The filmstrip's episode is the evaluation's: same initial state, same outcome.
    out = tmp_path / "log.jsonl"
    assert cli.main(base + ["--episodes", "1", "-o", str(out), "--quiet"]) == 0
    assert json.loads(out.read_text())["steps"] == 5
    assert cli.main(base) == 2
    assert "needs -o/--output" in capsys.readouterr().err


def test_experiment_preset_seeds_and_workers():
    from keypose.errors import KeyposeError
    from keypose.transfer.experiment import PRESETS, choose_preset

    chosen = choose_preset("cpu", workers=1, seeds=[0, 1])
    assert chosen.seeds == [0, 1] and chosen.workers == 1
    assert PRESETS["cpu"].seeds == [0]  # the preset itself is not changed
    assert choose_preset("paper").seeds == [0, 1, 2]
    for bad in ([], [0, 0], [-1]):
        with pytest.raises(KeyposeError, match="--seeds"):
            choose_preset("cpu", seeds=bad)
    with pytest.raises(KeyposeError, match="--preset"):
        choose_preset("gpu")
    from keypose import cli

    assert cli.main(["experiment", "transfer", "-o", "unused", "--seeds", "0,x"]) == 2


def test_experiment_table_aggregates_checkpoints(tmp_path):
    from keypose.transfer.experiment import PRESETS, Experiment
    from keypose.transfer.report import markdown, plot
    from keypose.transfer.rollout import EpisodeResult, StageTimes, outcome_of

    exp = Experiment(tmp_path, PRESETS["cpu"], tasks=("can",), robots=("UR5e",), methods=("kp+reach",))
    outcomes = {20: [1, 1, 0, 0], 25: [1, 1, 1, 0], 30: [1, 1, 1, 1]}
    for epoch, successes in outcomes.items():
        path = exp.episodes_log("can", "UR5e", "kp+reach", 0, epoch)
        path.parent.mkdir(parents=True, exist_ok=True)
        rows = [
            EpisodeResult(
                "can",
                "UR5e",
                "kp+reach",
                0,
                e,
                0,
                bool(ok),
                100,
                13,
                0.5,
                0.25,
                None,
                StageTimes(predictor=0.1, filter=0.1, policy=0.3, simulation=5.0),
                0.1 if ok else 0.01,
                outcome_of(bool(ok), 0.1 if ok else 0.01),
            ).to_dict()
            for e, ok in enumerate(successes)
        ]
        path.write_text("".join(json.dumps(r) + "\n" for r in rows))
    cell = exp.table()[("can", "UR5e", "kp+reach")]
    assert cell["checkpoints"] == 3 and cell["episodes"] == 12
    assert cell["mean"] == pytest.approx(0.75) and cell["std"] == pytest.approx(np.std([0.5, 0.75, 1.0]))
    assert cell["acceptance"] == 0.5 and cell["fallback"] == 0.25
    assert cell["outcomes"] == {"success": 9, "not lifted": 3, "lifted, not placed": 0}
    assert cell["planning_share"] == pytest.approx(0.5 / 5.0)
    text = markdown(exp.table())
    assert "| can | UR5e | 75.0 +- 20.4 (3 x 4) | 96.0 / 89.1 / 91.3 |" in text
    assert "| can | UR5e | kp+reach | 50.0 % | 25.0 % | - |" in text
    assert plot(exp.table(), tmp_path / "chart.png").stat().st_size > 1000
    assert exp.episodes_log("can", "UR5e", "kp+reach", 0, 20).name == "can_UR5e_kp-reach_s0_e0020.jsonl"


def test_experiment_stages_create_their_output_folders(tmp_path):
    """From nothing: the first stage (scripted demos, whose writer refuses a missing folder)
    writes into a root that does not exist yet."""
    from keypose.transfer.experiment import PRESETS, Experiment

    exp = Experiment(tmp_path / "fresh", PRESETS["cpu"], tasks=("can",))
    exp._cli(
        ["demos", "--task", "can", "-n", "1", "--seed", "0", "-o", str(exp.data("can")), "--workers", "1", "--quiet"]
    )
    with RobomimicDataset(exp.data("can")) as ds:
        assert ds.demo_names == ["demo_0"]


def test_grasp_probe_on_the_experts_own_actions():
    """The probe on a scripted Square demo replayed from its seed: the fingers count as closed
    where the recorded opening first fell 1 cm below the widest so far (a few steps after the
    closing command), on the handle and across it; the lift comes after the demo's true detach; no
    observation lies outside the demo's own range."""
    from keypose.layout import GRIPPER_QPOS, OBJECT_Z
    from keypose.nn import MinMax
    from keypose.sim.episode import Recorder, attempt_seeds
    from keypose.sim.expert import ExpertConfig
    from keypose.transfer.rollout import CLOSED_BY, GraspProbe

    recorder = Recorder("square", config=ExpertConfig.preset("ph"))
    demo = next(e for e in (recorder.record(3, a) for a in range(6)) if e.success)
    env = recorder.env
    recorded = np.concatenate(
        [demo.obs[key].reshape(len(demo.actions), -1)[:, :width] for key, width in keypose.layout.OBS_KEYS], axis=1
    )
    rows = [obs_vector(simenv.reset(env, attempt_seeds(3, demo.attempt)[0]))]
    probe = GraspProbe(env, "square", MinMax.fit(recorded, 1e-6))
    probe.observe(-1, rows[0], 0.0)
    for step, action in enumerate(demo.actions[:-1]):
        env.step(action)
        rows.append(obs_vector(simenv.observe(env)))
        probe.observe(step, rows[-1], float(rows[-1][OBJECT_Z] - rows[0][OBJECT_Z]))
    np.testing.assert_allclose(np.stack(rows), recorded, atol=1e-9)  # the replay is the demo
    facts = probe.facts()
    width = recorded[:, GRIPPER_QPOS][:, 0] - recorded[:, GRIPPER_QPOS][:, 1]
    widest = np.maximum.accumulate(width)
    closed = int(np.flatnonzero(width <= widest - CLOSED_BY)[0])  # row r follows step r - 1
    assert facts["close_step"] == closed - 1
    command = int(np.flatnonzero(demo.actions[:, -1] > 0)[0])
    assert command <= facts["close_step"] <= command + 10
    assert facts["close_offset"] < 0.02 and facts["close_angle_deg"] < 8.0
    assert demo.events["detach"][0] <= facts["lift_step"] < demo.events["release"][0]
    assert 0.999 < facts["max_abs_obs"] <= 1.0 + 1e-9
