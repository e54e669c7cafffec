"""The notebooks of notebooks/ run top to bottom (tracker issue 11).

Each notebook is executed by nbclient in a fresh kernel of this interpreter
(a kernel spec written to a temporary folder, so no installed kernel is
picked up), from the repository root, at the CI size
(``JAXMPC_NOTEBOOK_SIZE=ci``), with its files written under a temporary
folder (``JAXMPC_NOTEBOOK_OUT``), with JAX's persistent compilation cache
off and most of XLA's optimisations off as in the rest of the suite (see
``conftest.py``; the default walk and the float32 tuning in test_commands.py
are what compiles fully).

The committed notebooks carry no outputs; the executed copies must show
their figures inline and write the files they say they write.
"""

import json
import sys
from pathlib import Path

import nbformat
import pytest
from jupyter_client.kernelspec import KernelSpecManager
from jupyter_client.manager import KernelManager
from nbclient import NotebookClient

ROOT = Path(__file__).resolve().parents[1]
NOTEBOOKS = sorted((ROOT / "notebooks").glob("*.ipynb"))
KERNEL = "jaxmpc-test"
CELL_TIMEOUT = 3600
"""Seconds one cell may take: a closed-loop compilation takes 1-4 minutes on two idle cores, far longer on a loaded machine."""

EXPECTED = {
    "01_quickstart": dict(figures=5, files=["velocity_tracking.png"]),
    "02_sweeps": dict(figures=2, files=["k_by_vx_ci/results.csv", "k_by_vx_ci/config.json", "k_by_vx_ci/heatmap.png"]),
    "03_tuning": dict(figures=1, files=[]),
    "04_rerun": dict(figures=0, files=["turn.rrd"]),
}
"""Per notebook: the least number of inline figures and the files it writes (under its output folder)."""


def test_every_notebook_is_checked():
    assert sorted(p.stem for p in NOTEBOOKS) == sorted(EXPECTED)


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.stem)
def test_notebook_is_committed_clean_and_reads_the_size(path):
    nb = nbformat.read(path, as_version=4)
    nbformat.validate(nb)
    code = [c for c in nb.cells if c.cell_type == "code"]
    assert code and nb.cells[0].cell_type == "markdown"
    assert all(not c.outputs and c.execution_count is None for c in code), "commit notebooks without outputs"
    assert "JAXMPC_NOTEBOOK_SIZE" in code[0].source
    assert nb.metadata.kernelspec.language == "python"


@pytest.fixture(scope="module")
def kernel_dir(tmp_path_factory):
    """A kernel spec running ipykernel on this interpreter (the venv's)."""
    root = tmp_path_factory.mktemp("kernels")
    (root / KERNEL).mkdir()
    spec = dict(argv=[sys.executable, "-m", "ipykernel_launcher", "-f", "{connection_file}"],
                display_name="jaxmpc tests", language="python")
    (root / KERNEL / "kernel.json").write_text(json.dumps(spec))
    return root


def _figures(nb):
    return sum("image/png" in out.get("data", {}) for c in nb.cells if c.cell_type == "code" for out in c.outputs)


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.stem)
def test_notebook_runs_top_to_bottom(path, kernel_dir, tmp_path, monkeypatch):
    monkeypatch.setenv("JAXMPC_NOTEBOOK_SIZE", "ci")
    monkeypatch.setenv("JAXMPC_NOTEBOOK_OUT", str(tmp_path))
    monkeypatch.setenv("JAX_ENABLE_COMPILATION_CACHE", "false")
    monkeypatch.setenv("JAXMPC_CACHE", "off")
    nb = nbformat.read(path, as_version=4)
    km = KernelManager(kernel_name=KERNEL, kernel_spec_manager=KernelSpecManager(kernel_dirs=[str(kernel_dir)]))
    # nbclient shuts down only the kernels it starts itself: without this every notebook's kernel (2-4 GB)
    # stayed alive to the end of the suite.
    try:
        NotebookClient(nb, km=km, timeout=CELL_TIMEOUT, resources={"metadata": {"path": str(ROOT)}}).execute()
    finally:
        if km.has_kernel:
            km.shutdown_kernel(now=True)
    assert not km.is_alive()

    code = [c for c in nb.cells if c.cell_type == "code"]
    assert [c.execution_count for c in code] == list(range(1, len(code) + 1))
    assert not [o for c in code for o in c.outputs if o.output_type == "error"]
    assert "size ci:" in "".join(o.get("text", "") for o in code[0].outputs)
    expected = EXPECTED[path.stem]
    assert _figures(nb) >= expected["figures"]
    for name in expected["files"]:
        written = tmp_path / path.stem / name
        assert written.is_file() and written.stat().st_size > 0, name
