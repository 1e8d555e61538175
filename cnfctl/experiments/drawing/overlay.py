"""Annotated frames of an episode: what ``play.gif`` and a run's ``rollout.gif`` show.

:class:`Overlay` wraps the environment so that each ``render()`` says the step (and time), the
distance of the peg to the hole's bottom and whether the peg is in. It needs only gymnasium,
numpy and PIL, so that training (:mod:`cnfctl.experiments.launch.artifacts`) draws its GIF
without importing ``cnfctl play`` (:mod:`cnfctl.experiments.inspection.play`) or Table I.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np


def annotate(frame: np.ndarray, lines: list[str], inserted: bool) -> np.ndarray:
    """``frame`` with ``lines`` of text in a band at its top; the band is green once the peg
    is in (``inserted``), else dark grey. Text size follows the frame's height."""
    from PIL import Image, ImageDraw, ImageFont

    img = Image.fromarray(frame)
    draw = ImageDraw.Draw(img)
    size = max(10, frame.shape[0] // 30)
    font = ImageFont.load_default(size=size)
    band = int(size * 1.3) * len(lines) + size // 2
    colour = (20, 120, 40) if inserted else (40, 40, 40)
    draw.rectangle((0, 0, frame.shape[1], band), fill=colour)
    for i, text in enumerate(lines):
        draw.text((size // 2, size // 4 + i * int(size * 1.3)), text, fill="white", font=font)
    return np.asarray(img)


class Overlay(gym.Wrapper):
    """The environment with annotated frames: ``render()`` adds the step (and time), the
    distance of the peg to the hole's bottom and whether the peg is in (success), and from the
    first success on the step at which it went in."""

    def reset(self, **kwargs: Any) -> Any:
        obs, info = self.env.reset(**kwargs)
        self.t, self.info, self.inserted_at = 0, info, None
        return obs, info

    def step(self, action: Any) -> Any:
        out = self.env.step(action)
        self.t, self.info = self.t + 1, out[4]
        if self.info.get("is_success") and self.inserted_at is None:
            self.inserted_at = self.t
        return out

    def render(self) -> Any:
        frame = self.env.render()
        env = self.env.unwrapped
        ok = bool(self.info.get("is_success"))
        state = "peg in" if ok else "peg not in"
        if self.inserted_at is not None:
            state += f" (went in at step {self.inserted_at})"
        lines = [
            f"step {self.t}/{env.horizon}  t = {self.t * env.time_step:.2f} s",
            f"distance {100 * float(self.info.get('distance', float('nan'))):.1f} cm   {state}",
        ]
        return annotate(frame, lines, ok)
