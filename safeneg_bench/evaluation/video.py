"""Videos of episodes: MuJoCo's offscreen OpenGL backend chosen and checked (:func:`prepare_gl`),
an episode played with an agent's ``act`` in a rendering environment (:func:`render_frames`), and
its frames written as a GIF or an MP4 (:func:`write_video`). A result's episode as a video, its
agent loaded from the checkpoint, is :func:`safeneg_bench.runs.render.render_result`.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from safeneg_bench.errors import BenchError
from safeneg_bench.evaluation.rollout import Episode, check_actions
from safeneg_bench.tasks import TaskSpec, get_task

GL_BACKENDS = {  # MUJOCO_GL value: (library, Debian packages)
    "egl": ("EGL", "apt-get install libegl1 libgl1-mesa-dri"),
    "osmesa": ("OSMesa", "apt-get install libosmesa6"),
}


def prepare_gl() -> str:
    """Choose MuJoCo's offscreen OpenGL backend and check that it works; returns its name.

    ``MUJOCO_GL`` when set (egl or osmesa), else EGL when its library is installed, else OSMesa.
    Call it before mujoco is imported: mujoco picks its backend at import. Raises a one-line
    BenchError naming the backend that is missing or failed."""
    import ctypes.util
    import sys

    chosen = os.environ.get("MUJOCO_GL", "").lower()
    if chosen and chosen not in GL_BACKENDS:
        raise BenchError(f"MUJOCO_GL={chosen} cannot render offscreen: use egl or osmesa")
    if not chosen:
        found = [name for name, (library, _) in GL_BACKENDS.items() if ctypes.util.find_library(library)]
        if not found:
            raise BenchError(
                "no OpenGL backend for rendering: neither EGL (libEGL) nor OSMesa (libOSMesa) is"
                f" installed ({GL_BACKENDS['egl'][1]}, or {GL_BACKENDS['osmesa'][1]})"
            )
        chosen = found[0]
        os.environ["MUJOCO_GL"] = chosen
    if "mujoco" in sys.modules and os.environ.get("MUJOCO_GL", "").lower() != chosen:
        raise BenchError(f"mujoco was imported before MUJOCO_GL={chosen} was set")
    try:
        import mujoco

        model = mujoco.MjModel.from_xml_string("<mujoco><worldbody><geom size='0.1'/></worldbody></mujoco>")
        renderer = mujoco.Renderer(model, 8, 8)
        renderer.update_scene(mujoco.MjData(model))
        renderer.render()
        renderer.close()
    except Exception as err:  # noqa: BLE001 - whatever the GL stack raises, one line naming the backend
        library, install = GL_BACKENDS[chosen]
        first = (str(err).strip().splitlines() or [type(err).__name__])[0][:160]
        raise BenchError(
            f"MUJOCO_GL={chosen}: the {library} backend does not work here ({type(err).__name__}:"
            f" {first}); install it ({install}) or set MUJOCO_GL to another backend"
        ) from None
    return chosen


def render_frames(
    act, task: TaskSpec | str, seed: int, batch: int = 1, row: int = 0, every: int = 2, size: int = 320
) -> tuple[list[np.ndarray], Episode, float]:
    """Play the episode of ``seed`` with ``act`` (called on ``batch`` rows, the episode's in row
    ``row``, as in the evaluation) in a rendering environment and keep every ``every``-th frame;
    returns the frames, the episode played and the frames per second of real time. Needs an
    OpenGL backend (:func:`prepare_gl`)."""
    spec = get_task(task) if isinstance(task, str) else task
    options = {"width": size, "height": size} if spec.kind == "navigation" else {}
    env = spec.make_env(render_mode="rgb_array", **options)
    low, high = env.action_space.low, env.action_space.high
    obs, _ = env.reset(seed=int(seed))
    frames = [env.render()]
    rows = np.zeros((batch, spec.obs_dim), dtype=np.float32)
    ret = cost = 0.0
    length = 0
    done = False
    while not done:
        rows[:] = np.asarray(obs, dtype=np.float32)
        action = check_actions(act(rows.copy()), batch, spec.act_dim, low, high)[row]
        obs, reward, terminated, truncated, info = env.step(action)
        ret += float(reward)
        cost += float(info["cost"])
        length += 1
        done = terminated or truncated
        if length % every == 0 or done:
            frames.append(env.render())
    fps = float(env.metadata.get("render_fps", 50)) / every
    env.close()
    return frames, Episode(int(seed), ret, cost, length), fps


def check_video_format(path: Path) -> None:
    """Before any rendering: a format this machine can write."""
    import shutil

    suffix = path.suffix.lower()
    if suffix not in (".gif", ".mp4"):
        raise BenchError(f"{path}: unknown video format {suffix or '(none)'}; use .gif or .mp4")
    if suffix == ".mp4" and shutil.which("ffmpeg") is None:
        raise BenchError(f"{path}: writing .mp4 needs ffmpeg on PATH, which is not there; write a .gif")


def write_video(path: str | os.PathLike, frames: Sequence[np.ndarray], fps: float) -> Path:
    """A GIF (Pillow) or an MP4 (needs ffmpeg on PATH); a one-line BenchError otherwise."""
    import shutil
    import subprocess

    path = Path(path)
    check_video_format(path)
    suffix = path.suffix.lower()
    path.parent.mkdir(parents=True, exist_ok=True)
    if suffix == ".gif":
        from PIL import Image

        images = [Image.fromarray(np.asarray(frame, dtype=np.uint8)) for frame in frames]
        images[0].save(path, save_all=True, append_images=images[1:], duration=max(20, round(1000 / fps)), loop=0)
        return path
    if suffix == ".mp4":
        ffmpeg = shutil.which("ffmpeg")
        height, width = np.asarray(frames[0]).shape[:2]
        command = [
            ffmpeg,
            "-y",
            "-loglevel",
            "error",
            "-f",
            "rawvideo",
            "-pix_fmt",
            "rgb24",
            "-s",
            f"{width}x{height}",
            "-r",
            f"{fps:g}",
            "-i",
            "-",
            "-pix_fmt",
            "yuv420p",
            "-vf",
            "pad=ceil(iw/2)*2:ceil(ih/2)*2",
            str(path),
        ]
        data = b"".join(np.ascontiguousarray(frame, dtype=np.uint8).tobytes() for frame in frames)
        done = subprocess.run(command, input=data, capture_output=True)
        if done.returncode != 0:
            raise BenchError(f"{path}: ffmpeg failed ({done.stderr.decode(errors='replace').strip()[:160]})")
    return path
