"""The VLM step over real HTTP: a chat-completions server on loopback, started here, replays
recorded answers (well-formed, fenced, truncated, wrong schema, hallucinated frames, 429, 500,
slow) to the real client; no mocks."""

from __future__ import annotations

import base64
import io
import json
import socket
import threading
import time
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path

import numpy as np
import pytest

import keypose
from keypose import cli
from keypose.sim.synthetic import write_synthetic_dataset
from keypose.vlm import (
    ChatClient,
    ResponseCache,
    SampledFrames,
    TaskContext,
    VLMError,
    analyze_demo,
    extract_json,
    parse_answer,
    prompt_text,
    sample_frame_indices,
    shipped_context,
)

COUNT = 12  # images per analysis in these tests


class ReplayServer:
    """A loopback HTTP server that answers chat-completions requests from a script."""

    def __init__(self):
        self.script: list[dict] = []
        self.requests: list[dict] = []
        server = self

        class Handler(BaseHTTPRequestHandler):
            def do_POST(self):  # noqa: N802 (http.server's naming)
                length = int(self.headers.get("Content-Length", 0))
                raw = self.rfile.read(length)
                server.requests.append({"path": self.path, "headers": dict(self.headers), "body": json.loads(raw)})
                step = (
                    server.script.pop(0)
                    if server.script
                    else {"status": 500, "raw": '{"error": {"message": "no recorded answer left"}}'}
                )
                time.sleep(step.get("delay", 0.0))
                if "raw" in step:
                    payload = step["raw"].encode()
                else:
                    payload = json.dumps(
                        {
                            "id": f"chatcmpl-{len(server.requests)}",
                            "object": "chat.completion",
                            "model": step.get("model", server.requests[-1]["body"]["model"]),
                            "choices": [
                                {
                                    "index": 0,
                                    "finish_reason": step.get("finish", "stop"),
                                    "message": {"role": "assistant", "content": step["content"]},
                                }
                            ],
                            "usage": {"prompt_tokens": 1000, "completion_tokens": 200},
                        }
                    ).encode()
                try:
                    self.send_response(step.get("status", 200))
                    for key, value in step.get("headers", {}).items():
                        self.send_header(key, value)
                    self.send_header("Content-Type", "application/json")
                    self.send_header("Content-Length", str(len(payload)))
                    self.end_headers()
                    self.wfile.write(payload)
                except (BrokenPipeError, ConnectionResetError):
                    pass  # the client gave up (timeout test)

            def log_message(self, *args):
                pass

        self.httpd = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self.httpd.daemon_threads = True
        self.thread = threading.Thread(target=self.httpd.serve_forever, kwargs={"poll_interval": 0.02}, daemon=True)
        self.thread.start()
        self.url = f"http://127.0.0.1:{self.httpd.server_address[1]}/v1"

    def answer(self, content: str, **step) -> "ReplayServer":
        self.script.append({"content": content, **step})
        return self

    def fail(self, status: int, message: str = "busy", **step) -> "ReplayServer":
        self.script.append({"status": status, "raw": json.dumps({"error": {"message": message}}), **step})
        return self

    def close(self) -> None:
        self.httpd.shutdown()
        self.httpd.server_close()


@pytest.fixture
def server():
    s = ReplayServer()
    yield s
    s.close()


@pytest.fixture(scope="module")
def dataset(tmp_path_factory) -> Path:
    return write_synthetic_dataset(
        tmp_path_factory.mktemp("vlm") / "demos.hdf5", n_demos=3, seed=5, kinds=("pick_place", "regrasp", "hesitant")
    )


@pytest.fixture(autouse=True)
def no_ambient_configuration(monkeypatch):
    for name in ("KEYPOSE_VLM_BASE_URL", "KEYPOSE_VLM_MODEL", "KEYPOSE_VLM_API_KEY"):
        monkeypatch.delenv(name, raising=False)


def client_for(server: ReplayServer, tmp_path: Path, **options) -> ChatClient:
    options.setdefault("backoff", 0.01)
    options.setdefault("timeout", 10.0)
    return ChatClient(server.url, cache=ResponseCache(tmp_path / "cache"), verbose=False, **options)


def answer_for(k: dict) -> str:
    """A well-formed answer (sampled-frame numbers) with the frames of ``k``."""
    return json.dumps(
        {
            "subtask1": {
                "targeting": {"start": 0, "end": k["grasp"], "description": "reach for the nut handle"},
                "interaction": {
                    "start": k["grasp"],
                    "end": k["detach"],
                    "description": "close on the handle and lift",
                    "connections": [[["robot", "nut"], "grasp", k["grasp"]], [["nut", "table"], "detach", k["detach"]]],
                },
            },
            "subtask2": {
                "targeting": {"start": k["detach"], "end": k["interact"], "description": "carry the nut over the peg"},
                "interaction": {
                    "start": k["interact"],
                    "end": k["release"],
                    "description": "lower the nut onto the peg and open",
                    "connections": [
                        [["nut", "peg"], "interact", k["interact"]],
                        [["robot", "nut"], "release", k["release"]],
                    ],
                },
                "result": {
                    "start": k["release"],
                    "end": k["land"],
                    "description": "the nut drops around the peg",
                    "connections": [[["nut", "peg"], "land", k["land"]]],
                },
            },
        }
    )


GOOD = dict(grasp=3, detach=4, interact=7, release=8, land=9)


def analyze(dataset, client, **options):
    options.setdefault("count", COUNT)
    options.setdefault("images", "schematic")
    options.setdefault("size", 64)
    return analyze_demo(dataset, 0, task="square", client=client, progress=False, **options)


def test_well_formed_answer_gives_trajectory_frames(server, dataset, tmp_path):
    server.answer(answer_for(GOOD))
    analysis = analyze(dataset, client_for(server, tmp_path))
    frames = analysis.sampled.frames
    assert len(frames) == COUNT and frames[0] == 0
    assert frames[-1] == analysis.document["meta"]["reference_length"] - 1
    got = {e.primitive: e.frame for e in analysis.workflow.events}
    # Image k shows trajectory frame frames[k]: the conversion is a lookup, not k / 20 seconds.
    assert got == {name: frames[k] for name, k in GOOD.items()}
    assert analysis.workflow.events[0].edge == ("robot", "nut")
    assert analysis.document["subtask2"]["result"]["end"] == frames[GOOD["land"]]
    # The request: default model, system prompt, the instructions, then label + image per frame.
    (request,) = server.requests
    assert request["path"] == "/v1/chat/completions"
    body = request["body"]
    assert body["model"] == "qwen3-vl-235b-a22b-instruct"
    assert "Authorization" not in request["headers"]
    system, user = body["messages"]
    assert system["role"] == "system"
    parts = user["content"]
    assert '"nut"' in parts[0]["text"] and "from 0 to 11" in parts[0]["text"]
    images = [p for p in parts if p["type"] == "image_url"]
    labels = [p["text"] for p in parts[1:] if p["type"] == "text"]
    assert labels == [f"frame {k}" for k in range(COUNT)]
    assert len(images) == COUNT
    from PIL import Image

    header, data = images[5]["image_url"]["url"].split(",", 1)
    assert header == "data:image/jpeg;base64"
    assert Image.open(io.BytesIO(base64.b64decode(data))).size == (64, 64)


def test_fenced_answer_with_prose_and_thinking(server, dataset, tmp_path):
    text = (
        "<think>The gripper closes around image 3, so...</think>\nHere is the workflow:\n"
        f"```json\n{answer_for(GOOD)}\n```\nLet me know if you need anything else."
    )
    server.answer(text)
    analysis = analyze(dataset, client_for(server, tmp_path))
    assert analysis.workflow.events[0].frame == analysis.sampled.frames[3]


def test_truncated_answer_is_a_clear_error(server, dataset, tmp_path):
    server.answer(answer_for(GOOD)[:140], finish="length")
    with pytest.raises(keypose.WorkflowError) as error:
        analyze(dataset, client_for(server, tmp_path), repair=0)
    message = str(error.value)
    assert "demos.hdf5: demo_0: VLM answer" in message
    assert "incomplete" in message and "truncated" in message
    assert "cut the answer off at max_tokens" in message


def test_unusable_answer_is_sent_back_and_the_repair_is_used(server, dataset, tmp_path):
    server.answer(answer_for(dict(GOOD, land=57)))
    server.answer(answer_for(GOOD))
    client = client_for(server, tmp_path)
    analysis = analyze(dataset, client)
    assert analysis.attempts == 2
    assert len(server.requests) == 2
    followup = server.requests[1]["body"]["messages"]
    assert followup[-2]["role"] == "assistant"
    assert "frame 57 was never shown" in followup[-1]["content"]
    # The usable answer is cached under the first request: a rerun asks nothing.
    again = analyze(dataset, client)
    assert again.answer.cached and len(server.requests) == 2


@pytest.mark.parametrize(
    "mutate, message",
    [
        (
            lambda d: d["subtask1"]["interaction"]["connections"][0].insert(0, "robot"),
            "answer.subtask1.interaction.connections[0]: ",
        ),
        (lambda d: d["subtask1"].pop("targeting"), "'targeting' is a required property"),
        (
            lambda d: d.update({"summary": "a pick and place"}),
            "VLM answer: unknown key 'summary'; expected subtask1, subtask2, ...",
        ),
        (
            lambda d: d["subtask1"]["interaction"].update({"objects": ["nut"]}),
            "VLM answer.subtask1.interaction: unknown key 'objects'; expected start, end, description, connections",
        ),
        (
            lambda d: d["subtask2"]["interaction"].update({"start": "late"}),
            "answer.subtask2.interaction.start: 'late' is not of type 'integer'",
        ),
        (lambda d: d["subtask1"]["interaction"]["connections"][0].__setitem__(1, "pinch"), "unknown primitive 'pinch'"),
        (
            lambda d: d["subtask1"]["interaction"]["connections"][1][0].__setitem__(1, "counter"),
            "entity 'counter' is not in the task context (robot, nut, table, peg)",
        ),
        (
            lambda d: d["subtask2"]["interaction"]["connections"][1].__setitem__(2, 2),
            "events out of time order: release at frame 2 (subtask2.interaction) comes after interact",
        ),
        (
            lambda d: d["subtask2"]["result"]["connections"][0].__setitem__(2, 57),
            "answer.subtask2.result.connections[0]: frame 57 was never shown (the images are numbered 0 to 11)",
        ),
        (lambda d: d.update({"subtask3": d.pop("subtask2")}), "subtasks must be numbered 1..2"),
    ],
)
def test_bad_answers_are_rejected_naming_the_entry(server, dataset, tmp_path, mutate, message):
    document = json.loads(answer_for(GOOD))
    mutate(document)
    server.answer(json.dumps(document))
    with pytest.raises(keypose.WorkflowError) as error:
        analyze(dataset, client_for(server, tmp_path), repair=0)
    assert message in str(error.value)


def test_aliases_and_case_are_accepted(server, dataset, tmp_path):
    document = json.loads(answer_for(GOOD))
    document["subtask1"]["interaction"]["connections"][0][0] = ["Gripper", "square nut"]
    document["subtask1"]["interaction"]["connections"][1][1] = "Detach"
    document["subtask2"]["result"]["connections"][0][1] = "attach_drop"
    server.answer(json.dumps(document))
    analysis = analyze(dataset, client_for(server, tmp_path))
    assert analysis.workflow.events[0].edge == ("robot", "nut")
    assert [e.primitive for e in analysis.workflow.events][-1] == "land"


def test_429_then_success_honours_retry_after(server, dataset, tmp_path):
    server.fail(429, "rate limited", headers={"Retry-After": "0"})
    server.fail(503, "warming up")
    server.answer(answer_for(GOOD))
    analysis = analyze(dataset, client_for(server, tmp_path, retries=3))
    assert len(server.requests) == 3
    assert analysis.workflow.events[0].frame == analysis.sampled.frames[3]


def test_persistent_500_gives_up_with_the_reason(server, dataset, tmp_path):
    for _ in range(3):
        server.fail(500, "CUDA out of memory")
    with pytest.raises(VLMError, match=r"HTTP 500: CUDA out of memory \(gave up after 3 attempts\)"):
        analyze(dataset, client_for(server, tmp_path, retries=2))
    assert len(server.requests) == 3


def test_client_errors_are_not_retried_and_hint_at_the_fix(server, dataset, tmp_path):
    server.fail(401, "invalid api key")
    with pytest.raises(
        VLMError,
        match=r"HTTP 401: invalid api key; the server wants an API key: "
        r"set \$KEYPOSE_VLM_API_KEY",
    ):
        analyze(dataset, client_for(server, tmp_path))
    server.fail(404, "model not found")
    with pytest.raises(VLMError, match="check the base URL"):
        analyze(dataset, client_for(server, tmp_path, model="qwen-typo"))
    assert len(server.requests) == 2


def test_non_chat_response_is_a_clear_error(server, dataset, tmp_path):
    server.script.append({"raw": "<html>gateway</html>"})
    with pytest.raises(VLMError, match="not a chat completion"):
        analyze(dataset, client_for(server, tmp_path))


def test_unreachable_server_is_a_clear_error(dataset, tmp_path):
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]  # closed when the block ends: nobody listens there
    client = ChatClient(f"http://127.0.0.1:{port}/v1", retries=1, backoff=0.01, verbose=False)
    with pytest.raises(
        VLMError,
        match=r"cannot connect .*is the server running\? .*"
        r"\(gave up after 2 attempts\)",
    ):
        analyze(dataset, client)


def test_slow_server_times_out(server, dataset, tmp_path):
    server.answer(answer_for(GOOD), delay=1.5)
    with pytest.raises(VLMError, match=r"no answer within 0.3 s \(timeout"):
        analyze(dataset, client_for(server, tmp_path, timeout=0.3, retries=0))


def test_cache_is_keyed_by_frames_prompt_and_model(server, dataset, tmp_path):
    server.answer(answer_for(GOOD)).answer(answer_for(GOOD)).answer(answer_for(GOOD))
    first = analyze(dataset, client_for(server, tmp_path))
    assert not first.answer.cached
    assert len(list((tmp_path / "cache").glob("*.json"))) == 1
    second = analyze(dataset, client_for(server, tmp_path))  # a new client, same folder
    assert second.answer.cached and len(server.requests) == 1
    assert second.document["subtask1"] == first.document["subtask1"]
    analyze(dataset, client_for(server, tmp_path, model="another-vlm"))  # other model: asked
    assert len(server.requests) == 2
    analyze(dataset, client_for(server, tmp_path), count=COUNT - 1)  # other frames: asked
    assert len(server.requests) == 3
    assert len(list((tmp_path / "cache").glob("*.json"))) == 3
    server.answer(answer_for(GOOD))
    analyze(dataset, client_for(server, tmp_path), use_cache=False)  # the cache is bypassed
    assert len(server.requests) == 4


def test_api_key_comes_from_the_environment_only(server, dataset, tmp_path, monkeypatch):
    monkeypatch.setenv("KEYPOSE_VLM_API_KEY", "sk-test-123")
    monkeypatch.setenv("MY_DASHSCOPE_KEY", "sk-other")
    server.answer(answer_for(GOOD)).answer(answer_for(GOOD))
    analyze(dataset, client_for(server, tmp_path))
    assert server.requests[0]["headers"]["Authorization"] == "Bearer sk-test-123"
    analyze(dataset, client_for(server, tmp_path, api_key_env="MY_DASHSCOPE_KEY"), use_cache=False)
    assert server.requests[1]["headers"]["Authorization"] == "Bearer sk-other"
    assert "sk-test-123" not in json.dumps(server.requests[0]["body"])


def test_base_url_and_model_from_the_environment(server, monkeypatch):
    monkeypatch.setenv("KEYPOSE_VLM_BASE_URL", server.url + "/")
    monkeypatch.setenv("KEYPOSE_VLM_MODEL", "qwen3-vl-235b-a22b-thinking")
    client = ChatClient()
    assert client.url == server.url + "/chat/completions"
    assert client.model == "qwen3-vl-235b-a22b-thinking"
    monkeypatch.delenv("KEYPOSE_VLM_BASE_URL")
    with pytest.raises(VLMError, match="no VLM server configured: pass --base-url or set KEYPOSE_VLM_BASE_URL"):
        ChatClient()
    with pytest.raises(VLMError, match="must start with http"):
        ChatClient("localhost:8000/v1")


def test_cli_analyze_then_label_every_demo(server, dataset, tmp_path, capsys):
    server.answer(answer_for(GOOD))
    workflow = tmp_path / "workflow.json"
    code = cli.main(
        [
            "analyze",
            str(dataset),
            "--demo",
            "0",
            "--task",
            "square",
            "-o",
            str(workflow),
            "--base-url",
            server.url,
            "--num-frames",
            str(COUNT),
            "--images",
            "schematic",
            "--size",
            "64",
            "--cache-dir",
            str(tmp_path / "cache"),
            "--quiet",
        ]
    )
    out = capsys.readouterr().out
    assert code == 0, out
    assert "image 3 -> frame" in out and f"wrote {workflow}" in out
    document = json.loads(workflow.read_text())
    assert document["meta"]["reference_demo"] == "demo_0"
    assert document["meta"]["frame_labels"] == "sampled"
    assert len(document["meta"]["frames"]) == COUNT
    # Refuses to overwrite without --force; the cached answer serves the second run.
    assert cli.main(["analyze", str(dataset), "-o", str(workflow), "--task", "square", "--base-url", server.url]) == 2
    assert "exists; pass --force" in capsys.readouterr().err
    labels = tmp_path / "labels.hdf5"
    assert (
        cli.main(["label", str(dataset), "--task", "square", "--workflow", str(workflow), "-o", str(labels), "--quiet"])
        == 0
    )
    out = capsys.readouterr().out
    assert "labelled 3 demos" in out
    stored = keypose.read_labels(labels)
    assert stored["workflow"]["meta"]["reference_demo"] == "demo_0"
    assert [e["primitive"] for e in stored["demos"]["demo_1"]["events"]] == [
        "grasp",
        "detach",
        "interact",
        "release",
        "land",
    ]


def test_cli_errors_are_one_line(dataset, tmp_path, capsys):
    code = cli.main(["analyze", str(dataset), "--task", "square", "-o", str(tmp_path / "w.json")])
    assert code == 2
    err = capsys.readouterr().err
    assert err.startswith("keypose analyze: error: no VLM server configured")
    assert cli.main(["analyze", str(dataset), "--demo", "9", "--task", "square", "--print-prompt"]) == 2
    assert "no demo 'demo_9' (it has 3: demo_0, demo_1, demo_2)" in capsys.readouterr().err
    assert cli.main(["analyze", str(dataset), "--task", "tool_hang", "--print-prompt"]) == 2
    assert "no shipped task context for 'tool_hang'" in capsys.readouterr().err
    assert cli.main(["analyze", str(tmp_path / "missing.hdf5"), "--task", "square", "--print-prompt"]) == 2
    assert capsys.readouterr().err.strip().endswith("missing.hdf5: no such file")
    assert cli.main(["analyze", str(dataset), "--task", "square", "--images", "render", "--print-prompt"]) == 2
    assert "cannot re-render" in capsys.readouterr().err


def test_cli_print_prompt_needs_no_server(dataset, tmp_path, capsys):
    context = tmp_path / "context.json"
    context.write_text(
        json.dumps(
            {
                "task": "stack",
                "description": "Stack the red cube on the green cube.",
                "objects": ["red cube"],
                "surfaces": ["table", "green cube"],
                "notes": "The cubes are 5 cm wide.",
            }
        )
    )
    saved = tmp_path / "frames"
    assert (
        cli.main(
            [
                "analyze",
                str(dataset),
                "--context",
                str(context),
                "--print-prompt",
                "--fps",
                "1",
                "--images",
                "schematic",
                "--size",
                "64",
                "--save-frames",
                str(saved),
                "--quiet",
            ]
        )
        == 0
    )
    out = capsys.readouterr().out
    assert "Task: Stack the red cube on the green cube." in out
    assert '"red cube"' in out and "The cubes are 5 cm wide." in out
    assert "sampled uniformly at 1 frames per second" in out
    assert len(list(saved.glob("image_*_frame_*.png"))) > 3


def test_sampled_frames_conversion():
    frames = tuple(sample_frame_indices(95, fps=5))
    assert frames[:4] == (0, 4, 8, 12) and frames[-1] == 94
    sampled = SampledFrames(frames, 95, fps=5.0)
    assert sampled.to_trajectory(3, "x") == 12
    # The authors' slip: reading image number 3 as 3 / 20 s of the 20 Hz demo gives frame 3.
    assert sampled.to_trajectory(3, "x") != 3
    assert len(frames) == 25
    with pytest.raises(
        keypose.WorkflowError,
        match=r"frame 25 was never shown \(the images are "
        r"numbered 0 to 24\)",
    ):
        sampled.to_trajectory(len(frames), "x")
    trajectory = SampledFrames(frames, 95, labels="trajectory")
    assert trajectory.to_trajectory(13, "x") == 13
    with pytest.raises(keypose.WorkflowError, match="outside the demo"):
        trajectory.to_trajectory(95, "x")
    assert sample_frame_indices(95, count=5) == [0, 24, 47, 70, 94]
    assert sample_frame_indices(3, count=10) == [0, 1, 2]
    with pytest.raises(keypose.KeyposeError, match="either a sampling rate"):
        sample_frame_indices(10)


def test_extract_json_edge_cases():
    assert extract_json('Sure! {"a": 1} trailing') == {"a": 1}
    assert extract_json('```\n{"b": 2}\n```') == {"b": 2}
    assert extract_json('```python\nx = {}\n```\n```json\n{"c": 3}\n```') == {"c": 3}
    for text, message in [
        ("", "empty"),
        ("no json here", "no JSON object"),
        ('{"a": [1, 2', "incomplete"),
        ("<think>still thinking", "<think>"),
        ('{"a": 1,, "b": 2}', "not valid JSON"),
    ]:
        with pytest.raises(keypose.WorkflowError, match=message):
            extract_json(text)


def test_parse_with_trajectory_labels_and_the_prompt_text():
    context = shipped_context("square")
    sampled = SampledFrames((0, 10, 20, 30, 40, 50, 60, 70, 80, 90), 100, labels="trajectory")
    text = answer_for(dict(grasp=20, detach=30, interact=60, release=70, land=80))
    document = parse_answer(text, sampled, context)
    assert document["subtask1"]["interaction"]["connections"][0] == [["robot", "nut"], "grasp", 20]
    assert "the frame of the recording (0 to 99)" in prompt_text(context, sampled)


def test_task_context_validation(tmp_path):
    with pytest.raises(keypose.WorkflowError, match="missing objects"):
        TaskContext.from_dict({"description": "x", "surfaces": []})
    with pytest.raises(keypose.WorkflowError, match="unknown key"):
        TaskContext.from_dict({"description": "x", "objects": ["a"], "surfaces": [], "colour": 1})
    with pytest.raises(keypose.WorkflowError, match="alias 'thing' points to 'b'"):
        TaskContext.from_dict({"description": "x", "objects": ["a"], "surfaces": [], "aliases": {"thing": "b"}})
    with pytest.raises(keypose.WorkflowError, match="appear twice: a"):
        TaskContext.from_dict({"description": "x", "objects": ["a"], "surfaces": ["A"]})
    bad = tmp_path / "bad.json"
    bad.write_text("{")
    with pytest.raises(keypose.WorkflowError, match="not valid JSON"):
        TaskContext.load(bad)
    assert shipped_context("can").canonical(" Soda  CAN ") == "can"


def test_images_from_the_dataset_and_from_a_render_folder(tmp_path):
    import h5py
    from PIL import Image

    from keypose.vlm import demo_images

    path = write_synthetic_dataset(tmp_path / "images.hdf5", n_demos=1, seed=2)
    with h5py.File(path, "a") as f:
        n = f["data/demo_0/obs/robot0_eef_pos"].shape[0]
        pixels = np.zeros((n, 32, 32, 3), dtype=np.uint8)
        pixels[:, :, :, 0] = (np.arange(n) % 256)[:, None, None]  # red channel = frame number
        f["data/demo_0/obs/agentview_image"] = pixels
    shown = demo_images(path, "demo_0", count=5, size=48, progress=False)
    assert shown.source == "dataset images obs/agentview_image"
    assert shown.sampled.labels == "sampled" and len(shown.images) == 5
    corner = np.asarray(shown.images[2])[40, 40]  # below the label box
    assert corner[0] == shown.sampled.frames[2] % 256 and shown.images[2].size == (48, 48)
    with pytest.raises(keypose.DatasetError, match="no image key obs/wrist_image"):
        demo_images(path, "demo_0", count=5, image_key="wrist_image", progress=False)
    # A folder as keypose render writes it: trajectory frame numbers on the images.
    folder = tmp_path / "render"
    folder.mkdir()
    frames = [0, 10, 20, n - 1]
    for t in frames:
        Image.new("RGB", (40, 40), (t % 256, 0, 0)).save(folder / f"frame_{t:05d}.png")
    (folder / "frames.json").write_text(
        json.dumps({"demo": "demo_0", "frames": frames, "files": [f"frame_{t:05d}.png" for t in frames]})
    )
    shown = demo_images(path, "demo_0", frames_dir=folder, progress=False)
    assert shown.sampled.labels == "trajectory" and list(shown.sampled.frames) == frames
    text = prompt_text(shipped_context("square"), shown.sampled)
    assert f"frame of the recording (0 to {n - 1})" in text
    (folder / "frames.json").write_text(json.dumps({"demo": "demo_5", "frames": [0], "files": ["x"]}))
    with pytest.raises(keypose.DatasetError, match="holds frames of demo_5, not demo_0"):
        demo_images(path, "demo_0", frames_dir=folder, progress=False)


def test_the_example_in_the_prompt_uses_frames_that_exist():
    context = shipped_context("can")
    for count in (4, 12, 80):
        sampled = SampledFrames(tuple(range(0, 4 * count, 4)), 4 * count)
        example = json.loads(prompt_text(context, sampled).rsplit("\n", 1)[1])
        document = parse_answer(json.dumps(example), sampled, context)  # a valid answer
        assert document["subtask1"]["interaction"]["connections"][0][0] == ["robot", "can"]


def test_the_api_key_never_appears_in_messages(server, dataset, tmp_path, monkeypatch):
    monkeypatch.setenv("KEYPOSE_VLM_API_KEY", "sk-secret-4711")
    # A 401 whose body echoes the request's Authorization header, and a non-chat answer that
    # does the same.
    server.fail(401, "bad key: Bearer sk-secret-4711")
    with pytest.raises(VLMError) as refused:
        analyze(dataset, client_for(server, tmp_path, retries=0))
    assert "sk-secret-4711" not in str(refused.value) and "***" in str(refused.value)
    server.script.append({"raw": '{"echo": "Authorization: Bearer sk-secret-4711"}'})
    with pytest.raises(VLMError) as odd:
        analyze(dataset, client_for(server, tmp_path, retries=0), use_cache=False)
    assert "sk-secret-4711" not in str(odd.value)


def test_redirects_are_not_followed(server, dataset, tmp_path, monkeypatch):
    monkeypatch.setenv("KEYPOSE_VLM_API_KEY", "sk-secret-4711")
    elsewhere = ReplayServer()
    try:
        elsewhere.answer(answer_for(GOOD))
        server.script.append({"status": 307, "raw": "", "headers": {"Location": elsewhere.url}})
        with pytest.raises(VLMError, match="redirect to .* does not follow redirects"):
            analyze(dataset, client_for(server, tmp_path, retries=0))
        assert elsewhere.requests == []  # the key went nowhere else
    finally:
        elsewhere.close()


def test_slow_drip_and_huge_answers_are_bounded(dataset, tmp_path):
    import socketserver

    class Drip(socketserver.BaseRequestHandler):
        def handle(self):
            self.request.recv(65536)
            self.request.sendall(b"HTTP/1.1 200 OK\r\nContent-Type: application/json\r\nContent-Length: 100000\r\n\r\n")
            for _ in range(200):  # a byte every 0.05 s: each read is quick, the whole is not
                try:
                    self.request.sendall(b" ")
                except OSError:
                    return
                time.sleep(0.05)

    drip = socketserver.ThreadingTCPServer(("127.0.0.1", 0), Drip)
    drip.daemon_threads = True
    threading.Thread(target=drip.serve_forever, daemon=True).start()
    try:
        client = ChatClient(f"http://127.0.0.1:{drip.server_address[1]}/v1", timeout=0.5, retries=0, verbose=False)
        start = time.monotonic()
        with pytest.raises(VLMError, match="no answer within 0.5 s"):
            client.complete([{"role": "user", "content": "hi"}])
        assert time.monotonic() - start < 3
    finally:
        drip.shutdown()
        drip.server_close()
    big = ReplayServer()
    try:
        big.answer("x" * 5000)
        client = ChatClient(big.url, retries=0, verbose=False, max_answer_bytes=1000)
        with pytest.raises(VLMError, match="sent more than 1000 bytes"):
            client.complete([{"role": "user", "content": "hi"}])
    finally:
        big.close()


def test_pathological_answers_are_clear_errors():
    from keypose.errors import WorkflowError

    with pytest.raises(WorkflowError, match="nested too deeply"):
        extract_json('{"a": ' * 5000 + "1" + "}" * 5000)
    with pytest.raises(WorkflowError, match="unreadable JSON"):
        extract_json('{"frame": ' + "9" * 5000 + "}")
