"""The example notebook runs top to bottom against a daemon and draws its figures."""

import os
import re
from pathlib import Path

import nbformat
from nbclient import NotebookClient

from conftest import REPO

NOTEBOOK = REPO / "examples" / "notebooks" / "watch-a-scan.ipynb"


def test_the_notebook_runs_against_a_daemon_and_draws_fig4(daemon, tmp_path, monkeypatch):
    monkeypatch.setenv("SHAKER_SOCKET", str(daemon.socket))
    monkeypatch.setenv("SHAKER_NOTEBOOK_OUT", str(tmp_path / "out"))
    monkeypatch.setenv("SHAKER_NOTEBOOK_TIMEOUT_S", "90")
    nb = nbformat.read(NOTEBOOK, as_version=4)
    NotebookClient(nb, timeout=120, kernel_name="python3",
                   resources={"metadata": {"path": str(tmp_path)}}).execute()
    executed = Path(os.environ.get("SHAKER_NOTEBOOK_EXECUTED", tmp_path / NOTEBOOK.name))
    executed.parent.mkdir(parents=True, exist_ok=True)
    nbformat.write(nb, executed)
    images = [o for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", [])
              if "image/png" in o.get("data", {})]
    # The live trial plot and Fig. 4.
    assert len(images) >= 2, [c.get("outputs") for c in nb.cells if c.cell_type == "code"]
    # The live plot's loop got every trial as an event (its reader drains the stream while it
    # draws), as many as the run's journal holds.
    text = "".join(o.get("text", "") for c in nb.cells if c.cell_type == "code"
                   for o in c.get("outputs", []))
    m = re.search(r"(\d+) trials came as events; the run's trial journal has (\d+)", text)
    assert m and m.group(1) == m.group(2) and int(m.group(1)) > 20, text
    assert (tmp_path / "out" / "scan.json").exists()
    assert (tmp_path / "out" / "fig4-phase-diagram.png").stat().st_size > 10_000
