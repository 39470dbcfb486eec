"""silentfail builder: simulate perturbed ALOHA episodes and write them as LeRobot v3 datasets."""

import os

# MuJoCo picks its OpenGL platform at first import; headless machines need EGL (on a GPU where the
# driver offers it, otherwise Mesa's software rasterizer). Set before any submodule imports mujoco.
os.environ.setdefault("MUJOCO_GL", "egl")
