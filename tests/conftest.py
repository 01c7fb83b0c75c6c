"""Test-wide settings: headless rendering, one torch thread."""
import os

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")  # pygame windows (render_mode="human") without a display
os.environ.setdefault("SDL_AUDIODRIVER", "dummy")
os.environ.setdefault("MPLBACKEND", "Agg")

import torch  # noqa: E402

torch.set_num_threads(1)
