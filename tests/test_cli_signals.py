"""Ctrl-C at every named stage of hdao-fit and hdao-render (a real SIGINT the process sends
itself on entering the stage, through the test-only HDAO_TEST_INTERRUPT_AT): exit code 130,
one line on stderr, no traceback, and nothing new in --out but finished renders."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

from fit._signals import TEST_STAGE_ENV

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
MAIN = {"fit": "fit_main", "render": "render_main"}
PROG = {"fit": "hdao-fit", "render": "hdao-render"}
SMALL = ["--scene", "crevices", "--views", "1", "--resolution", "16", "--spp", "4",
         "--no-progress"]
FIT = [*SMALL, "--kernel-scale", "1", "--no-grid"]

pytestmark = pytest.mark.xdist_group("cli_signals")  # one shared render and compile cache


def run_cli(which: str, args: list[str], stage: str | None = None, timeout: float = 300):
    """The command as installed: its main with no arguments reads them from sys.argv."""
    code = f"from fit.cli import {MAIN[which]}; {MAIN[which]}()"
    env = {k: v for k, v in os.environ.items() if k != TEST_STAGE_ENV}
    if stage is not None:
        env[TEST_STAGE_ENV] = stage
    return subprocess.run([sys.executable, "-c", code, *args], cwd=ROOT, env=env,
                          capture_output=True, text=True, timeout=timeout)


def files(folder) -> list[str]:
    return sorted(os.path.relpath(os.path.join(d, f), folder)
                  for d, _, fs in os.walk(folder) for f in fs)


def assert_interrupted(proc, which: str) -> None:
    assert proc.returncode == 130, proc.stderr
    assert proc.stderr.splitlines() == [f"{PROG[which]}: interrupted"], proc.stderr
    assert "Traceback" not in proc.stdout


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    return str(tmp_path_factory.mktemp("cli-cache"))


# the stages every run reaches in a few seconds; the rest wait for a solve
FAST_FIT = ["parse", "imports", "render", "gc"]
SLOW_FIT = ["compile", "solve", "report", "write"]


@pytest.mark.parametrize("stage", [*FAST_FIT,
                                   *(pytest.param(s, marks=pytest.mark.slow) for s in SLOW_FIT)])
def test_fit_interrupted_at_a_stage_exits_130_with_one_line(stage, cache, tmp_path):
    out = tmp_path / "out"
    proc = run_cli("fit", [*FIT, "--cache", cache, "--out", str(out)], stage)
    assert_interrupted(proc, "fit")
    assert not out.exists() or files(out) == []
    # the cache holds finished renders only, and XLA's compiled solves
    assert [f for f in files(cache) if not f.startswith("jax")] in (
        [], ["crevices.exr", "crevices.json"])


@pytest.mark.parametrize("stage", ["parse", "imports", "render", "report", "write"])
def test_render_interrupted_at_a_stage_exits_130_with_one_line(stage, tmp_path):
    out = tmp_path / "gt"
    proc = run_cli("render", [*SMALL, "--out", str(out)], stage)
    assert_interrupted(proc, "render")
    finished = ["crevices.exr", "crevices.json"]
    # up to its render the folder stays empty; after it, only the finished render is there
    got = files(out) if out.exists() else []
    assert got == ([] if stage in ("parse", "imports", "render") else finished)


def test_a_rerun_after_an_interrupt_reuses_the_finished_render(tmp_path):
    out = tmp_path / "gt"
    assert_interrupted(run_cli("render", [*SMALL, "--out", str(out)], "write"), "render")
    proc = run_cli("render", [*SMALL, "--out", str(out)])
    assert proc.returncode == 0, proc.stderr
    assert "crevices.exr: cached" in proc.stdout
    assert files(out) == ["crevices.exr", "crevices.json", "crevices.png", "run.json"]


def test_a_finished_command_exits_0_past_the_interpreter_teardown(tmp_path):
    out = tmp_path / "gt"
    proc = run_cli("render", [*SMALL, "--out", str(out)])
    assert proc.returncode == 0 and proc.stderr == "", proc.stderr
