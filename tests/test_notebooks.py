"""The notebooks run headless (nbclient), in fast mode, with this interpreter, without errors.

A kernel spec written into a temporary ``JUPYTER_PATH`` (searched first) points at
``sys.executable``, so the notebooks import the package under test whatever kernels the
machine has. ``HYPERIK_NOTEBOOK_FAST=1`` shortens the runs.
"""

from __future__ import annotations

import json
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

import hyperik_pin as hk

nbformat = pytest.importorskip("nbformat")
nbclient = pytest.importorskip("nbclient")
pytest.importorskip("ipykernel")
pytest.importorskip("matplotlib")
pytest.importorskip("meshcat")

ROOT = Path(__file__).resolve().parents[1]
NOTEBOOKS = ROOT / "notebooks"
KERNEL = "hyperik-pin-test"
NAMES = ("01_torus_inspection", "02_prototype", "03_solver_comparison")


@pytest.fixture(scope="module")
def kernel(tmp_path_factory: pytest.TempPathFactory) -> Iterator[str]:
    """A kernel spec for this interpreter, and the environment of the fast runs."""
    jupyter = tmp_path_factory.mktemp("jupyter")
    spec = jupyter / "kernels" / KERNEL
    spec.mkdir(parents=True)
    (spec / "kernel.json").write_text(json.dumps({
        "argv": [sys.executable, "-m", "ipykernel_launcher", "-f", "{connection_file}"],
        "display_name": "hyperik-pin (tests)", "language": "python"}))
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("JUPYTER_PATH", str(jupyter))
        mp.setenv("JUPYTER_PLATFORM_DIRS", "1")  # jupyter_core's migration warning
        mp.setenv("HYPERIK_NOTEBOOK_FAST", "1")
        mp.setenv("MPLBACKEND", "Agg")
        mp.setenv("PYDEVD_DISABLE_FILE_VALIDATION", "1")  # debugpy's frozen-modules note
        yield KERNEL


def _outputs(nb: Any) -> list[Any]:
    return [out for cell in nb.cells if cell.cell_type == "code" for out in cell.outputs]


def _texts(nb: Any, mime: str = "text/plain") -> str:
    parts = []
    for out in _outputs(nb):
        if out.output_type == "stream":
            parts.append(out.text if mime == "text/plain" else "")
        elif mime in out.get("data", {}):
            parts.append(out.data[mime])
    return "\n".join(parts)


def _count(nb: Any, mime: str) -> int:
    return sum(mime in out.get("data", {}) for out in _outputs(nb))


@pytest.mark.parametrize("name", NAMES)
def test_notebook_is_stored_without_outputs(name: str) -> None:
    nb = nbformat.read(NOTEBOOKS / f"{name}.ipynb", as_version=4)
    nbformat.validate(nb)
    for cell in nb.cells:
        if cell.cell_type == "code":
            assert cell.outputs == [] and cell.execution_count is None, cell.source[:60]


@pytest.mark.parametrize("name", NAMES)
def test_notebook_executes(name: str, kernel: str) -> None:
    nb = nbformat.read(NOTEBOOKS / f"{name}.ipynb", as_version=4)
    client = nbclient.NotebookClient(nb, kernel_name=kernel, timeout=300,
                                     resources={"metadata": {"path": str(NOTEBOOKS)}})
    try:
        client.execute()
    except nbclient.exceptions.CellExecutionError as exc:  # the failing cell and traceback
        pytest.fail(f"{name}: {exc}")
    errors = [out for out in _outputs(nb) if out.output_type == "error"]
    assert not errors
    stderr = "".join(o.text for o in _outputs(nb) if o.output_type == "stream" and o.name == "stderr")
    assert "Warning" not in stderr, stderr

    text = _texts(nb)
    # The kernel imported the package under test, in fast mode.
    assert f"from {Path(hk.__file__).parent}" in text
    assert "fast mode" in text
    if name == "03_solver_comparison":
        table = _texts(nb, "text/markdown")
        for method in hk.available_solvers():
            assert f"| {method} |" in table
        for scenario in ("torus13", "prototype5"):
            assert f"| {scenario} |" in table
        assert "0 failures" in text
        assert _count(nb, "image/png") == 1
    else:
        # three thesis plots and the snapshot strip (and, for the prototype, the activations)
        assert _count(nb, "image/png") == (4 if name.startswith("01") else 5)
        replay = _texts(nb, "text/html")
        assert "<iframe srcdoc=" in replay and "MeshCat.Viewer" in replay
        assert "frames at 25 fps" in text
        assert "min clearance to" in text
