"""Every notebook in notebooks/ runs top to bottom (jupytext py:percent -> nbclient), with small
sizes injected after its `parameters` cell, and writes what it promises.

The kernel is a kernelspec written to a temp dir that runs this interpreter (the venv's python),
so a fresh machine with only `pip install -e .[all]` needs no `jupyter kernelspec install`.
"""

from __future__ import annotations

import json
import re
import sys
from pathlib import Path

import pytest

jupytext = pytest.importorskip("jupytext")
nbclient = pytest.importorskip("nbclient")
nbformat = pytest.importorskip("nbformat")
pytest.importorskip("ipykernel")

pytestmark = [pytest.mark.slow, pytest.mark.xdist_group("mitsuba")]

NOTEBOOKS = Path(__file__).resolve().parent.parent / "notebooks"
KERNEL = "hdao-diff-test"
CELL_TIMEOUT_S = 600


@pytest.fixture(scope="module")
def kernel_env(tmp_path_factory):
    """JUPYTER_PATH with a kernelspec for this interpreter; headless matplotlib in the kernel."""
    root = tmp_path_factory.mktemp("jupyter")
    spec = root / "kernels" / KERNEL
    spec.mkdir(parents=True)
    (spec / "kernel.json").write_text(json.dumps({
        "argv": [sys.executable, "-m", "ipykernel_launcher", "-f", "{connection_file}"],
        "display_name": "hdao-diff tests",
        "language": "python",
    }))
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("JUPYTER_PATH", str(root))
        mp.setenv("MPLBACKEND", "module://matplotlib_inline.backend_inline")
        yield


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    """One Mitsuba cache for every notebook of the run (01, 02 and 04 share the same render)."""
    return tmp_path_factory.mktemp("cache")


def parameters_cell(nb) -> int:
    tagged = [i for i, c in enumerate(nb.cells) if "parameters" in c.metadata.get("tags", [])]
    assert len(tagged) == 1, f"expected one cell tagged 'parameters', got {len(tagged)}"
    return tagged[0]


def execute(name: str, params: dict, workdir: Path):
    """Convert, inject `params` after the parameters cell (papermill style), run, and return the
    executed notebook (also written to workdir for inspection)."""
    nb = jupytext.read(NOTEBOOKS / f"{name}.py")
    i = parameters_cell(nb)
    declared = nb.cells[i].source
    for key in params:  # an injected name the notebook does not declare would be ignored
        assert re.search(rf"^{key}\s*=", declared, re.M), f"{name}: no parameter {key}"
    src = "\n".join(f"{k} = {v!r}" for k, v in params.items())
    nb.cells.insert(i + 1, nbformat.v4.new_code_cell(
        src, metadata={"tags": ["injected-parameters"]}))
    client = nbclient.NotebookClient(
        nb, kernel_name=KERNEL, timeout=CELL_TIMEOUT_S,
        resources={"metadata": {"path": str(NOTEBOOKS)}},
    )
    try:
        client.execute()
    finally:
        nbformat.write(nb, workdir / f"{name}.ipynb")
    return nb


def outputs(nb, kind: str):
    return [o for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", [])
            if o.output_type == kind]


def stdout(nb) -> str:
    return "".join(o.text for o in outputs(nb, "stream") if o.name == "stdout")


def check_ran(nb, min_figures: int) -> None:
    code = [c for c in nb.cells if c.cell_type == "code"]
    assert code and all(c.execution_count is not None for c in code), "a cell did not run"
    assert not outputs(nb, "error")
    stderr = "".join(o.text for o in outputs(nb, "stream") if o.name == "stderr")
    assert "Warning" not in stderr and "Traceback" not in stderr, stderr
    figures = [o for o in outputs(nb, "display_data") if "image/png" in o.get("data", {})]
    assert len(figures) >= min_figures, f"{len(figures)} figures, expected >= {min_figures}"


def test_01_quickstart(kernel_env, cache, tmp_path):
    out = tmp_path / "out"
    nb = execute("01_quickstart", {"RESOLUTION": (48, 48), "SPP": 16, "QUALITY": 2,
                                   "CACHE": str(cache), "OUT": str(out)}, tmp_path)
    check_ran(nb, min_figures=3)
    for f in ("ao.png", "valleys.png", "parameters.png"):
        assert (out / f).stat().st_size > 0
    text = stdout(nb)
    assert "max |torch - jax|" in text
    assert "48x48" in text  # the injected size reached the render


def test_02_fit_a_scene(kernel_env, cache, tmp_path):
    out = tmp_path / "out"
    nb = execute("02_fit_a_scene", {"RESOLUTION": (32, 32), "SPP": 16, "QUALITY": 2,
                                    "SEARCH_KERNEL_SCALE": False, "GRID": True,
                                    "CACHE": str(cache), "OUT": str(out)}, tmp_path)
    check_ran(nb, min_figures=2)
    for f in ("params.json", "run.json", "report.png", "hdao_constants.hlsl", "comparison.png",
              "stages.png"):
        assert (out / f).stat().st_size > 0
    params = json.loads((out / "params.json").read_text())
    assert params["quality"] == 2 and params["resolution"] == [32, 32]
    # the grid baseline scored at the same kernel scale: the fit must not lose to it
    assert params["mse_fitted"] <= 1.005 * params["mse_grid"]
    run = json.loads((out / "run.json").read_text())
    assert len(run["stages"]) >= 2 and len(run["kernel_scale_candidates"]) == 1
    assert "notebook ran in" in stdout(nb)


def test_04_learning_pipeline(kernel_env, cache, tmp_path):
    out = tmp_path / "out"
    nb = execute("04_learning_pipeline", {"RESOLUTION": (48, 48), "SPP": 16, "QUALITY": 2,
                                          "STEPS": 30, "CACHE": str(cache), "OUT": str(out)},
                 tmp_path)
    check_ran(nb, min_figures=2)
    for f in ("training.png", "before_after.png"):
        assert (out / f).stat().st_size > 0
    params = json.loads((out / "learned_params.json").read_text())
    assert params["quality"] == 2
    assert "30 steps in" in stdout(nb)


@pytest.mark.parametrize("study", ["docs", "tiny"])
def test_03_accuracy_vs_time(kernel_env, cache, tmp_path, study):
    """'docs' reads the committed docs/accuracy_vs_time.json (or, while it is missing, falls
    back like 'tiny'); 'tiny' points at a missing file, so the notebook runs `study --tiny`."""
    out = tmp_path / "out"
    params = {"CACHE": str(cache), "OUT": str(out), "FALLBACK_OUT": str(tmp_path / "study")}
    if study == "tiny":
        params["STUDY_JSON"] = str(tmp_path / "missing.json")
    nb = execute("03_accuracy_vs_time", params, tmp_path)
    check_ran(nb, min_figures=2)
    for f in ("tradeoff.png", "groundtruth.png"):
        assert (out / f).stat().st_size > 0
    docs = NOTEBOOKS.parent / "docs" / "accuracy_vs_time.json"
    fell_back = study == "tiny" or not docs.is_file()
    assert (tmp_path / "study" / "accuracy_vs_time.json").is_file() == fell_back
    data = json.loads(((tmp_path / "study") if fell_back else docs.parent)
                      .joinpath("accuracy_vs_time.json").read_text())
    markdown = "".join(o["data"].get("text/markdown", "") for o in outputs(nb, "display_data"))
    assert data["summary"]["sentence"] in markdown  # the advice is drawn from the loaded file
    for p in data["summary"]["per_quality"]:
        assert f"quality {p['quality']}" in markdown
