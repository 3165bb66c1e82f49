"""safeneg-bench render: a video of a result's episode where an OpenGL backend exists, and a
one-line error naming the backend where it does not."""

import ctypes.util
import os
import shutil
import subprocess
import sys

import numpy as np
import pytest
from PIL import Image

from safeneg_bench.errors import BenchError
from safeneg_bench.evaluation.video import GL_BACKENDS, prepare_gl
from safeneg_bench.runs.render import render_result
from safeneg_bench.runs.results import read_result

PROBE = "from safeneg_bench.evaluation.video import prepare_gl; print(prepare_gl())"


def cli(*args, **env):
    return subprocess.run(
        [sys.executable, "-m", "safeneg_bench.cli", *map(str, args)],
        capture_output=True,
        text=True,
        env={**os.environ, **env},
    )


def _backend() -> tuple[str | None, str]:
    """(the backend prepare_gl picks, '') or (None, its one-line reason), probed in a fresh process."""
    env = {k: v for k, v in os.environ.items() if k != "MUJOCO_GL"}
    probe = subprocess.run([sys.executable, "-c", PROBE], capture_output=True, text=True, env=env)
    if probe.returncode == 0:
        return probe.stdout.strip(), ""
    return None, (probe.stderr.strip().splitlines() or ["unknown"])[-1]


@pytest.fixture(scope="module")
def result_path(tiny_store):
    return tiny_store.result("bc-pref")


def test_render_writes_a_playable_gif_of_the_recorded_episode(result_path, tmp_path):
    backend, reason = _backend()
    if backend is None:
        pytest.skip(f"no OpenGL backend for MuJoCo's offscreen renderer here: {reason}")
    out = tmp_path / "episode.gif"
    done = cli("render", result_path, "--episode", 1, "--out", out, "--every", 10, "--size", 96)
    assert done.returncode == 0, done.stderr
    recorded = read_result(result_path).episodes[1]
    assert f"seed {recorded.seed}" in done.stdout and "the same as the result's" in done.stdout
    assert f"rendered with {backend}" in done.stdout
    with Image.open(out) as video:
        assert video.n_frames == recorded.length // 10 + 1 and video.size == (96, 96)
        frames = []
        for k in (0, video.n_frames - 1):
            video.seek(k)
            frames.append(np.asarray(video.convert("RGB"), dtype=int))
    assert frames[0].std() > 5  # a scene, not a blank frame
    assert np.abs(frames[0] - frames[1]).sum() > 0  # the robot has moved


def test_a_missing_backend_is_one_line_naming_it(result_path, tmp_path):
    missing = [name for name, (library, _) in GL_BACKENDS.items() if not ctypes.util.find_library(library)]
    done = cli("render", result_path, "--out", tmp_path / "x.gif", MUJOCO_GL="glfw")
    assert done.returncode == 2 and done.stderr.count("\n") == 1 and "MUJOCO_GL=glfw" in done.stderr
    if not missing:
        pytest.skip("EGL and OSMesa are both installed: no missing backend to name")
    done = cli("render", result_path, "--out", tmp_path / "x.gif", MUJOCO_GL=missing[0])
    assert done.returncode == 2 and done.stderr.count("\n") == 1, done.stderr
    assert f"MUJOCO_GL={missing[0]}" in done.stderr and GL_BACKENDS[missing[0]][1] in done.stderr
    assert not (tmp_path / "x.gif").exists()


def test_render_refuses_what_it_cannot_write_before_rendering(result_path, tmp_path):
    """Checked before the agent starts or anything renders: no OpenGL needed."""
    with pytest.raises(BenchError, match=r"unknown video format \.avi; use \.gif or \.mp4"):
        render_result(result_path, 0, tmp_path / "x.avi")
    with pytest.raises(BenchError, match="--episode 99, expected 0 to 3"):
        render_result(result_path, 99, tmp_path / "x.gif")
    if shutil.which("ffmpeg") is None:
        with pytest.raises(BenchError, match="writing .mp4 needs ffmpeg on PATH"):
            render_result(result_path, 0, tmp_path / "x.mp4")
    assert not list(tmp_path.iterdir())


def test_no_backend_at_all_is_one_line_naming_both(monkeypatch):
    monkeypatch.delenv("MUJOCO_GL", raising=False)
    monkeypatch.setattr(ctypes.util, "find_library", lambda name: None)
    with pytest.raises(BenchError) as raised:
        prepare_gl()
    message = str(raised.value)
    assert "\n" not in message and "neither EGL (libEGL) nor OSMesa (libOSMesa)" in message
    assert GL_BACKENDS["egl"][1] in message and GL_BACKENDS["osmesa"][1] in message
    assert "MUJOCO_GL" not in os.environ  # nothing chosen
