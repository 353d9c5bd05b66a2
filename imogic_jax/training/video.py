"""Offscreen videos of rollouts with `mujoco.Renderer`.

MuJoCo binds its OpenGL platform to MUJOCO_GL when it is first imported, and by the time a video
is wanted this process imported it long ago (without MUJOCO_GL, GLFW, which needs a display).
So the frames are rendered in a child process started with the platform chosen: MUJOCO_GL when
it is set, else EGL, then OSMesa. A child that cannot create a context says so and the next
platform is tried; when none can, the video is skipped with one logged notice. A GL driver that
crashes takes only the child down.

Run as `python -m imogic_jax.training.video MODEL.mjb QPOS.npy OUT FPS WIDTH HEIGHT CAMERA`
this module is that child.
"""

import importlib.util
import logging
import math
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import mujoco
import numpy as np

logger = logging.getLogger(__name__)

PLATFORMS = ("egl", "osmesa")
# GIF delays are whole centiseconds and many viewers slow down delays under 2 cs, so the video
# keeps at most this many frames per second of rollout (it still plays in real time).
MAX_VIDEO_FPS = 25
_CONTEXT_READY = "imogic_jax video: OpenGL context ready"
_PACKAGE_ROOT = Path(__file__).resolve().parents[2]


def _camera_id(model: mujoco.MjModel, camera: str | int | None) -> int:
    if camera is None:
        return -1
    if isinstance(camera, str):
        camera_id = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, camera)
        if camera_id < 0:
            names = [mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_CAMERA, i) for i in range(model.ncam)]
            raise ValueError(f"the model has no camera {camera!r}; its cameras are {names}")
        return camera_id
    if not -1 <= camera < model.ncam:
        raise ValueError(f"camera id {camera} is out of range: -1 (free camera) to {model.ncam - 1}")
    return int(camera)


def _can_write_mp4() -> bool:
    return all(importlib.util.find_spec(name) is not None for name in ("imageio", "imageio_ffmpeg"))


def _candidates() -> list[tuple[str, dict[str, str]]]:
    """(platform, child environment) to try in order."""
    requested = os.environ.get("MUJOCO_GL", "").strip()
    python_path = os.pathsep.join(filter(None, (str(_PACKAGE_ROOT), os.environ.get("PYTHONPATH"))))
    base = {**os.environ, "PYTHONPATH": python_path}
    if requested:
        return [(requested, base)]
    return [(name, {**base, "MUJOCO_GL": name, "PYOPENGL_PLATFORM": name}) for name in PLATFORMS]


def _last_line(text: str) -> str:
    lines = [line.strip() for line in text.splitlines() if line.strip()]
    return lines[-1][:160] if lines else "no message"


def render_rollout(model: mujoco.MjModel, qpos_trajectory: np.ndarray, path: str | Path, *,
                   fps: float, width: int = 480, height: int = 360,
                   camera: str | int | None = None) -> str | None:
    """Renders a rollout offscreen and writes it as a video; returns the file written, or None.

    qpos_trajectory: (T, nq) one configuration per row, `fps` rows per second of rollout; rows
    are skipped so that the video has at most MAX_VIDEO_FPS frames per second and plays in real
    time. The file is an MP4 when imageio and imageio-ffmpeg are installed, else an animated GIF
    (Pillow): `path` with its suffix replaced by .mp4 or .gif. camera: a camera name or id of
    the model, None for the free camera.

    Without an offscreen OpenGL context (no EGL or OSMesa, or MUJOCO_GL naming one that fails),
    or when rendering fails after the context was made, this logs one notice and returns None:
    a missing video never stops a run. Bad arguments raise ValueError.
    """
    qpos_trajectory = np.asarray(qpos_trajectory, dtype=np.float64)
    if qpos_trajectory.ndim != 2 or qpos_trajectory.shape[1] != model.nq or not len(qpos_trajectory):
        raise ValueError(f"qpos_trajectory must be (T, nq = {model.nq}) with T >= 1, "
                         f"got shape {qpos_trajectory.shape}")
    if fps <= 0:
        raise ValueError(f"fps must be positive, got {fps}")
    camera_id = _camera_id(model, camera)
    stride = math.ceil(fps / MAX_VIDEO_FPS)
    suffix = ".mp4" if _can_write_mp4() else ".gif"
    out = Path(path).with_suffix(suffix)
    out.parent.mkdir(parents=True, exist_ok=True)
    failures = []
    with tempfile.TemporaryDirectory(prefix="imogic_video_") as scratch:
        model_file, qpos_file = Path(scratch, "model.mjb"), Path(scratch, "qpos.npy")
        mujoco.mj_saveModel(model, str(model_file), None)
        np.save(qpos_file, qpos_trajectory[::stride])
        command = [sys.executable, "-m", __name__, str(model_file), str(qpos_file), str(out),
                   str(fps / stride), str(width), str(height), str(camera_id)]
        # Generous: software rendering of a 480x360 frame takes some 10 ms.
        timeout = 60.0 + 0.5 * len(qpos_trajectory[::stride])
        for platform, env in _candidates():
            try:
                child = subprocess.run(command, env=env, capture_output=True, text=True, timeout=timeout)
                ready, returncode, error = _CONTEXT_READY in child.stdout, child.returncode, child.stderr
            except subprocess.TimeoutExpired as expired:
                stdout = expired.stdout or ""
                stdout = stdout.decode(errors="replace") if isinstance(stdout, bytes) else stdout
                ready, returncode = _CONTEXT_READY in stdout, None
                error = f"timed out after {timeout:.0f} s"
            if returncode == 0:
                return str(out)
            if ready:
                logger.warning("rendering the rollout video with MUJOCO_GL=%s failed (%s): skipping it",
                               platform, _last_line(error))
                return None
            failures.append(f"MUJOCO_GL={platform}: {_last_line(error)}")
    logger.warning("no offscreen OpenGL context (%s; set MUJOCO_GL=egl or osmesa): skipping the "
                   "rollout video", "; ".join(failures))
    return None


def _write_video(frames: list[np.ndarray], path: Path, fps: float) -> None:
    if path.suffix == ".mp4":
        import imageio.v2 as imageio

        # Blocks of 8 pixels divide the default 480 x 360 frame, so ffmpeg need not rescale it.
        imageio.mimwrite(path, frames, fps=fps, macro_block_size=8)
        return
    from PIL import Image

    images = [Image.fromarray(frame) for frame in frames]
    images[0].save(path, save_all=True, append_images=images[1:], loop=0,
                   duration=round(1000.0 / fps))


def _render(argv: list[str]) -> None:
    model_file, qpos_file, out, fps, width_text, height_text, camera_id = argv
    model = mujoco.MjModel.from_binary_path(model_file)
    width, height = int(width_text), int(height_text)
    # The offscreen buffer must hold the frame; the model's default is 640 x 480.
    model.vis.global_.offwidth = max(model.vis.global_.offwidth, width)
    model.vis.global_.offheight = max(model.vis.global_.offheight, height)
    data = mujoco.MjData(model)
    frames = []
    with mujoco.Renderer(model, height=height, width=width) as renderer:
        print(_CONTEXT_READY, flush=True)
        for qpos in np.load(qpos_file):
            data.qpos[:] = qpos
            mujoco.mj_forward(model, data)
            renderer.update_scene(data, camera=int(camera_id))
            frames.append(renderer.render())
    _write_video(frames, Path(out), float(fps))


if __name__ == "__main__":
    _render(sys.argv[1:])
