"""Shared helpers of the report and grid tests: a small real model file and a short run."""

import numpy as np
import torch

from robot_app.ds.config import ModelConfig
from robot_app.ds.model import LyapunovDS, LyapunovNet

SCALE_M = 0.1  # the model's normalisation: 1 normalised unit = 0.1 m on the board
SPEED_SCALE = 2.0  # y_dot = -y at twice the speed: 0.1 m to 1 mm in ~2.3 s


def tiny_model_file(path, seed: int = 0):
    """An untrained Lyapunov DS with the linear dynamics y_dot = -y (stable for any invertible g), units m.

    Untrained, so it has no certificate (runs need ``force``); its V and field are real.
    """
    torch.manual_seed(seed)
    net = LyapunovNet(ModelConfig(dim=2, width=8, n_width=8, dynamics="linear")).double()
    LyapunovDS(net, np.array([0.02, -0.01]), np.full(2, SCALE_M), "m",
               provenance={"source": "untrained test model", "preset": "linear"}).save(path)
    return path


def full_page_screenshot(driver, path, width: int = 1280) -> None:
    """Resize the window to the page's height and save a PNG of the whole page."""
    height = int(driver.execute_script("return document.documentElement.scrollHeight"))
    driver.set_window_size(width, min(height + 20, 16000))
    driver.save_screenshot(str(path))
