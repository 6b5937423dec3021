"""notebooks/labelling.ipynb runs from top to bottom: once with the shipped workflow (no VLM
server), once against the loopback replay server of test_vlm (the VLM branch)."""

from __future__ import annotations

from pathlib import Path

import pytest

nbformat = pytest.importorskip("nbformat")
nbclient = pytest.importorskip("nbclient")

from test_vlm import GOOD, ReplayServer, answer_for  # noqa: E402

NOTEBOOK = Path(__file__).resolve().parents[2] / "notebooks" / "labelling.ipynb"


def run_notebook(tmp_path: Path) -> list:
    notebook = nbformat.read(NOTEBOOK, as_version=4)
    client = nbclient.NotebookClient(
        notebook, timeout=180, kernel_name="python3", resources={"metadata": {"path": str(tmp_path)}}
    )
    client.execute()
    return notebook.cells


def outputs(cells, kind: str) -> str:
    text = []
    for cell in cells:
        for output in cell.get("outputs", []):
            if kind == "text" and output.get("output_type") == "stream":
                text.append(output["text"])
            if kind == "image" and "image/png" in output.get("data", {}):
                text.append("image")
            if output.get("output_type") == "error":
                text.append(f"ERROR {output['ename']}: {output['evalue']}")
    return "\n".join(text)


@pytest.fixture
def environment(tmp_path, monkeypatch):
    monkeypatch.setenv("KEYPOSE_NOTEBOOK_OUT", str(tmp_path / "out"))
    monkeypatch.setenv("KEYPOSE_NOTEBOOK_SYNTHETIC", "1")
    monkeypatch.setenv("KEYPOSE_CACHE_DIR", str(tmp_path / "cache"))
    monkeypatch.setenv("MPLBACKEND", "module://matplotlib_inline.backend_inline")
    for name in ("KEYPOSE_NOTEBOOK_DATASET", "KEYPOSE_VLM_BASE_URL", "KEYPOSE_VLM_API_KEY"):
        monkeypatch.delenv(name, raising=False)
    return monkeypatch


def test_notebook_runs_with_the_shipped_workflow(tmp_path, environment):
    cells = run_notebook(tmp_path)
    text = outputs(cells, "text")
    assert "ERROR" not in text
    assert "using the shipped Square workflow" in text
    assert "labelled 6 demos" in text and "note demo_1: extra closing" in text
    assert outputs(cells, "image").count("image") >= 2  # the frames and the timeline
    assert (tmp_path / "out" / "labels.hdf5").exists()


def test_notebook_runs_the_vlm_step_when_a_server_is_configured(tmp_path, environment):
    server = ReplayServer()
    try:
        server.answer(answer_for(GOOD))
        environment.setenv("KEYPOSE_VLM_BASE_URL", server.url)
        cells = run_notebook(tmp_path)
    finally:
        server.close()
    text = outputs(cells, "text")
    assert "ERROR" not in text
    assert "workflow of demo_0" in text and "image 3 -> frame" in text
    assert len(server.requests) == 1
    assert list((tmp_path / "cache" / "vlm").glob("*.json"))
