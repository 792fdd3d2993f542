"""Renders and per-scene fits on a real two-node Ray cluster (one CPU each, bound to 127.0.0.1):
the same bytes and values as in process (pixel budgets included), a killed worker retried, an
interrupted driver's rerun reusing what finished, and an address where nothing listens failing
fast."""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import threading
import time
import warnings
from pathlib import Path

import numpy as np
import pytest

# Ray swaps a loopback address for the machine's outward IP unless this is set before it loads;
# the test cluster listens on 127.0.0.1 only (fit.cluster.connect sets it the same way)
os.environ.setdefault("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")
ray = pytest.importorskip("ray")
psutil = pytest.importorskip("psutil")

from fit import cluster  # noqa: E402
from fit import groundtruth as gt  # noqa: E402
from fit._signals import TEST_STAGE_ENV  # noqa: E402
from fit.scenes import get_scene  # noqa: E402

pytestmark = [pytest.mark.slow, pytest.mark.xdist_group("ray")]  # renders and fits on Ray

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
# a worker's process title while it runs a render task (whole, G-buffer or AO at a sample)
TASK_TITLES = ("ray::_render_task", "ray::_gbuffer_task", "ray::_trace_task")


@pytest.fixture(scope="module")
def address():
    """A head and one more node, one CPU each, on 127.0.0.1; stopped after the module."""
    from ray.cluster_utils import Cluster

    node = dict(num_cpus=1, node_ip_address="127.0.0.1", object_store_memory=80 * 2**20)
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=r"os\.fork\(\) was called")
        c = Cluster(initialize_head=True, connect=False,
                    head_node_args={**node, "include_dashboard": False})
        c.add_node(**node)
        c.wait_for_nodes()
    try:
        yield c.address
    finally:
        c.shutdown()


def _requests(scene, views, resolution=(32, 32), spp=16):
    return [cluster.RenderKey(scene, v, resolution, spp, None, 0) for v in range(views)]


def _render_tasks() -> list[psutil.Process]:
    out = []
    for p in psutil.process_iter(["cmdline"]):
        cmd = p.info["cmdline"] or []
        if cmd and cmd[0].startswith(TASK_TITLES):
            out.append(p)
    return out


def test_fit_on_the_cluster_equals_the_in_process_fit(address, tmp_path):
    from fit.app import run_fit

    kw = dict(resolution=(24, 24), spp=16, views=1, per_scene=True, kernel_scale=(1.0, 1.0),
              grid=False, progress=False, echo=lambda *a: None)
    scenes = ["crevices", "thin"]  # different effects: two fit groups, two tasks
    here = run_fit(scenes, cache=str(tmp_path / "c1"), out=str(tmp_path / "o1"), **kw)
    there = run_fit(scenes, cache=str(tmp_path / "c2"), out=str(tmp_path / "o2"), ray=address,
                    **kw)
    with cluster.connect(address):
        nodes = {n["NodeID"] for n in ray.nodes()}
    assert len(nodes) == 2
    for a, b in zip(here, there, strict=True):
        for g, h in zip(a["groundtruth"], b["groundtruth"], strict=True):
            assert g["exr_sha256"] == h["exr_sha256"]
            assert g["node"] == "local" and h["node"] in nodes
        for name in ("reject_radius", "accept_radius", "intensity"):
            assert b[name] == pytest.approx(a[name], rel=1e-6), name
        assert b["mse_fitted"] == pytest.approx(a["mse_fitted"], rel=1e-6)
    run = json.loads((tmp_path / "o2" / "thin" / "run.json").read_text())
    assert [(r["scene"], r["view"], r["cached"]) for r in run["renders"]] == [("thin", 0, False)]
    assert run["renders"][0]["node"] in nodes and run["renders"][0]["seconds"] > 0


BUDGET_ARGS = ["--scene", "terrain", "--views", "2", "--resolution", "32", "--spp", "16",
               "--pixel-seed", "3", "--no-progress"]  # terrain declares a mask: never drawn


def test_a_budgeted_render_on_the_cluster_equals_the_in_process_one(address, tmp_path):
    from fit.cli import render_main

    scene = get_scene("terrain", views=2)
    keys = _requests(scene, 2)
    here = cluster.render_samples(keys, tmp_path / "here", gt.PixelBudget(40, 3))
    there = tmp_path / "there"
    assert render_main([*BUDGET_ARGS, "--pixels", "40", "--out", str(there),
                        "--ray", address]) == 0
    run = json.loads((there / "run.json").read_text())
    with cluster.connect(address) as engine:
        nodes = {n["NodeID"] for n in ray.nodes()}
        again = cluster.render_samples(keys, there, gt.PixelBudget(40, 3), engine=engine)
        grown = cluster.render_samples(keys, there, gt.PixelBudget(80, 3), engine=engine)
        full = cluster.render_views(keys, there, engine=engine)
    for k, (a, s), (b, t), (g, u), f, rec in zip(keys, here, again, grown, full, run["renders"],
                                                strict=True):
        ref = gt.render(k, progress=False)
        np.testing.assert_array_equal(s.pixels, t.pixels)
        assert (ref.mask.reshape(-1)[t.pixels] > 0).all()
        for name in ("ao", "ao_var"):  # exactly the in-process and the full render's
            np.testing.assert_array_equal(t.take(getattr(b, name)), s.take(getattr(a, name)))
            np.testing.assert_array_equal(t.take(getattr(b, name)), t.take(getattr(ref, name)))
            np.testing.assert_array_equal(u.take(getattr(g, name)), u.take(getattr(ref, name)))
        np.testing.assert_array_equal(b.z, a.z)
        # the driver stored the same sparse store the in-process round does, rendered on Ray
        assert rec["node"] in nodes and rec["ao_traced"] == len(t) and not rec["cached"]
        for key in ("gbuffer_sha256", "ao_sha256", "ao_pixels"):
            assert b.meta[key] == a.meta[key], key
        assert b.meta["cached"] and b.meta["ao_traced"] == 0  # the rerun reuses it
        assert set(s.pixels) <= set(u.pixels) and g.meta["ao_traced"] == len(u) - len(t)
        # a full render completes the store: only the pixels it still lacks
        assert f.meta["ao_traced"] == int((ref.valid > 0).sum()) - len(u)
        for name in ("ao", "ao_var", "z", "valid"):
            np.testing.assert_array_equal(getattr(f, name), getattr(ref, name))
        assert not any(os.path.exists(p) for p in gt.sparse_paths(scene, k.view, there))
        side = json.loads(Path(gt.cache_paths(scene, k.view, there)[1]).read_text())
        assert side["exr_sha256"] == f.meta["exr_sha256"]
    assert [p for p in os.listdir(there) if ".tmp" in p] == []


def test_a_budgeted_fit_on_the_cluster_equals_the_in_process_fit(address, tmp_path):
    from fit.cli import fit_main

    args = [*BUDGET_ARGS, "--pixels", "60", "--no-grid", "--quality", "1"]
    assert fit_main([*args, "--out", str(tmp_path / "o1"), "--cache", str(tmp_path / "c1")]) == 0
    assert fit_main([*args, "--out", str(tmp_path / "o2"), "--cache", str(tmp_path / "c2"),
                     "--ray", address]) == 0
    a = json.loads((tmp_path / "o1" / "params.json").read_text())
    b = json.loads((tmp_path / "o2" / "params.json").read_text())
    for name in ("reject_radius", "accept_radius", "intensity"):
        assert b[name] == a[name], name
    mse = [k for k in a["report"] if k.startswith("mse_")]
    assert mse and all(b["report"][k] == a["report"][k] for k in mse)
    runs = [json.loads((tmp_path / o / "run.json").read_text()) for o in ("o1", "o2")]
    assert runs[1]["pixels"] == runs[0]["pixels"]  # the same samples, traced on Ray
    assert [r["ao_traced"] for r in runs[1]["renders"]] == [60, 60]
    assert all(r["node"] != "local" for r in runs[1]["renders"])


def test_a_killed_worker_is_retried_with_the_same_result(address, tmp_path):
    scene = get_scene("crevices", views=1)
    reqs = _requests(scene, 1, (64, 64), 256)
    (ref,) = cluster.render_views(reqs, tmp_path / "here")
    killed: list[int] = []
    stop = threading.Event()

    def kill_first_render():
        while not stop.is_set() and not killed:
            for p in _render_tasks():
                p.kill()  # SIGKILL: the worker dies mid-task, as on a lost machine
                killed.append(p.pid)
                break
            time.sleep(0.005)

    with cluster.connect(address) as engine:
        watcher = threading.Thread(target=kill_first_render, daemon=True)
        watcher.start()
        try:
            (got,) = cluster.render_views(reqs, tmp_path / "there", engine=engine)
        finally:
            stop.set()
            watcher.join()
    assert killed, "the render task was never seen running"
    assert got.meta["exr_sha256"] == ref.meta["exr_sha256"]
    assert [p for p in os.listdir(tmp_path / "there") if ".tmp" in p] == []


def test_an_interrupted_driver_reruns_only_what_had_not_finished(address, tmp_path):
    out = tmp_path / "gt"
    args = ["--scene", "crevices", "--views", "3", "--resolution", "128", "--spp", "1024",
            "--out", str(out), "--no-progress", "--ray", address]
    code = "from fit.cli import render_main; render_main()"  # the installed command
    # Ctrl-C (a real SIGINT) once the first render is stored: test-only, see fit._signals
    env = {**os.environ, "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER": "0",
           TEST_STAGE_ENV: "ray-result"}
    proc = subprocess.run([sys.executable, "-c", code, *args], cwd=ROOT, env=env,
                          capture_output=True, text=True, timeout=300)
    finished = sorted(p.name for p in out.glob("crevices.view*.json"))
    assert proc.returncode == 130, proc.stderr
    assert proc.stderr.splitlines() == ["hdao-render: interrupted"], proc.stderr
    assert len(finished) == 1, finished
    assert [p.name for p in out.iterdir() if ".tmp" in p.name] == []
    # Ctrl-C cancelled the renders still in flight (the driver's exit ends them regardless)
    deadline = time.monotonic() + 20
    while _render_tasks() and time.monotonic() < deadline:
        time.sleep(0.2)
    assert _render_tasks() == []

    from fit.cli import render_main

    assert render_main(args) == 0
    run = json.loads((out / "run.json").read_text())
    cached = sorted(f"crevices.view{r['view']}.json" for r in run["renders"] if r["cached"])
    assert cached == finished


@pytest.mark.parametrize("which", ["render", "fit"])
def test_ctrl_c_right_after_the_ray_tasks_are_submitted(which, address, tmp_path):
    main = {"render": "render_main", "fit": "fit_main"}[which]
    args = ["--scene", "crevices", "--views", "1", "--resolution", "32", "--spp", "64",
            "--no-progress", "--ray", address]
    args += (["--out", str(tmp_path / "gt")] if which == "render" else
             ["--out", str(tmp_path / "o"), "--cache", str(tmp_path / "c")])
    env = {**os.environ, "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER": "0", TEST_STAGE_ENV: "ray-submit"}
    proc = subprocess.run([sys.executable, "-c", f"from fit.cli import {main}; {main}()", *args],
                          cwd=ROOT, env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 130, proc.stderr
    assert proc.stderr.splitlines() == [f"hdao-{which}: interrupted"], proc.stderr
    for folder in (tmp_path / "gt", tmp_path / "o"):
        assert not folder.exists() or list(folder.iterdir()) == []
    deadline = time.monotonic() + 20
    while _render_tasks() and time.monotonic() < deadline:
        time.sleep(0.2)
    assert _render_tasks() == []


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.parametrize("form", ["{}", "ray://{}"])
def test_nothing_listening_fails_fast_with_one_line(form, tmp_path, capsys):
    from fit.cli import fit_main, render_main

    addr = form.format(f"127.0.0.1:{_free_port()}")
    for main in (render_main, fit_main):
        t0 = time.monotonic()
        rc = main(["--ray", addr, "--out", str(tmp_path / "o"), "--resolution", "8"])
        assert time.monotonic() - t0 < 30
        err = capsys.readouterr().err.strip().splitlines()
        assert rc == 1 and len(err) == 1 and addr in err[0], err
    assert not (tmp_path / "o").exists()


def test_a_node_with_another_mitsuba_variant_fails_naming_it(address, tmp_path):
    scene = get_scene("crevices", views=1)
    with cluster.connect(address) as engine:
        tasks = engine.run(cluster._render_task, [(_requests(scene, 1)[0], "scalar_spectral")],
                           desc="variant", progress=False)
        with pytest.raises(cluster.ClusterError) as info:
            list(tasks)
    text = str(info.value)
    assert len(text.splitlines()) == 1 and "node " in text and "scalar_spectral" in text
