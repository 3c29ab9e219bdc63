"""GIFs of evaluation episodes: what the policy saw, what its VAE made of it, and the hazard.

One frame per recorded step (every ``every``-th step, plus the last), panels left to right:

* ``BEV``: the observation's RGB composite (:func:`sumo_bev.channels.to_rgb`);
* one panel per head of the policy's VAE, decoded from ``mu``: ``rec`` (sigmoid -> RGB),
  ``plan`` (the ego's next 2 s, green), ``pred`` (the others' next 2 s, red, over the
  route channel in blue: their overlap is what the hazard measures);

and below them a strip with step, time, speed, action, reward, return and events, and the
hazard value over the episode so far (a line plot, drawn with cv2). Scripted policies have
no VAE: only the BEV panel and the text.
"""
from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from sumo_bev import channels

ROUTE = channels.INDEX["route"]
MAX_GIF_BYTES = 1_000_000
"""Recordings above this are re-encoded smaller (the docs keep GIFs of at most 1 MB)."""
FONT = cv2.FONT_HERSHEY_SIMPLEX


def action_text(action) -> str:
    """An action as the frame's caption shows it: '-' (none), the index, or a continuous command (+0.42)."""
    if action is None:
        return "-"
    return str(int(action)) if np.ndim(action) == 0 else " ".join(f"{float(v):+.2f}" for v in np.ravel(action))


def _label(img, text, org=(4, 14), scale=0.4, colour=(255, 255, 255)):
    cv2.putText(img, text, org, FONT, scale, (0, 0, 0), 3, cv2.LINE_AA)
    cv2.putText(img, text, org, FONT, scale, colour, 1, cv2.LINE_AA)


def _up(img, scale):
    return cv2.resize(img, None, fx=scale, fy=scale, interpolation=cv2.INTER_NEAREST)


def _mask_rgb(mask, colour, under=None):
    base = np.zeros((*mask.shape, 3), np.float32) if under is None else under.astype(np.float32)
    a = np.clip(mask, 0, 1)[..., None]
    return (base * (1 - a) + np.asarray(colour, np.float32) * a + 0.5).clip(0, 255).astype(np.uint8)


class EpisodeRecorder:
    """Collects frames of one episode; ``save`` writes the GIF atomically."""

    MIN_WIDTH = 384

    def __init__(self, policy, max_steps: int, dt: float, every: int = 2, scale: int = 2, title: str = ""):
        self.policy, self.max_steps, self.dt = policy, max(1, int(max_steps)), dt
        self.every, self.scale, self.title = max(1, int(every)), max(1, int(scale)), title
        self.frames: list[np.ndarray] = []
        self.hazards: list[float] = []
        self.ret = 0.0

    def add(self, obs, step: int, speed: float, action, reward: float | None, events: dict | None, final: bool = False):
        """obs: the BEV (11, H, W) the policy acts on at `step` (action None on the final frame)."""
        ex = self.policy.explain(obs) if hasattr(self.policy, "explain") else None
        h = ex.get("hazard") if ex else None
        self.hazards.append(np.nan if h is None else float(h))
        if reward is not None:
            self.ret += float(reward)
        if step % self.every and not final:
            return
        s = self.scale
        panels = [("BEV", _up(channels.to_rgb(obs), s))]
        if ex:
            heads = ex.get("heads", {})
            route = obs[ROUTE].astype(np.float32) / 255.0
            for name, out in heads.items():
                if name == "rec":
                    img = out
                elif name == "plan":
                    img = _mask_rgb(out, (60, 230, 90))
                else:
                    img = _mask_rgb(out, (240, 60, 60), _mask_rgb(route * 0.6, (40, 100, 200)))
                panels.append((f"{name} (VAE)", _up(img, s)))
        top = np.concatenate([p for _, p in panels], axis=1)
        for i, (name, p) in enumerate(panels):
            _label(top, name, (4 + i * p.shape[1], 14))
        if top.shape[1] < self.MIN_WIDTH:  # room for the text and the hazard plot
            top = np.concatenate([top, np.full((top.shape[0], self.MIN_WIDTH - top.shape[1], 3), 24, np.uint8)], 1)
        W = top.shape[1]
        strip = np.full((84, W, 3), 24, np.uint8)
        ev = events or {}
        flags = [n for n, k in (("CRASH", "collision"), ("RED LIGHT", "red_light"), ("GOAL", "goal_reached"),
                                ("OFF ROAD", "off_road")) if ev.get(k)]
        _label(strip, self.title, (4, 14), 0.38, (230, 230, 230))
        lines = [f"step {step}  t {step * self.dt:5.1f} s",
                 f"v {speed:4.1f} m/s  action {action_text(action)}",
                 f"r {0.0 if reward is None else reward:+6.2f}  return {self.ret:+8.1f}",
                 f"hazard {'n/a' if h is None else f'{h:+.4f}'}  " + " ".join(flags)]
        for j, t in enumerate(lines):
            _label(strip, t, (4, 30 + 15 * j), 0.36, (255, 120, 120) if (j == 3 and flags) else (230, 230, 230))
        self._plot(strip, x0=W // 2, x1=W - 4, y0=22)
        self.frames.append(np.concatenate([top, strip], axis=0))

    def _plot(self, strip, x0: int, x1: int, y0: int):
        if x1 - x0 < 40:
            return
        y1 = strip.shape[0] - 4
        hz = np.asarray(self.hazards, np.float64)
        ok = np.isfinite(hz)
        if not ok.any():
            return  # no VAE with a prediction head: no hazard
        cv2.rectangle(strip, (x0, y0), (x1, y1), (90, 90, 90), 1)
        _label(strip, "hazard", (x0 + 3, y0 + 11), 0.33)
        lo, hi = float(np.nanmin(hz)), float(np.nanmax(hz))
        if hi - lo < 1e-9:
            lo, hi = lo - 1e-3, hi + 1e-3
        _label(strip, f"[{lo:+.3f}, {hi:+.3f}]", (x0 + 60, y0 + 11), 0.33)
        top_y, bot_y = y0 + 15, y1 - 2
        xs = x0 + (x1 - x0) * np.arange(len(hz)) / self.max_steps
        ys = bot_y - (bot_y - top_y) * (hz - lo) / (hi - lo)   # the episode's range fills the box
        pts = np.stack([xs[ok], ys[ok]], 1).round().astype(np.int32)
        cv2.polylines(strip, [pts.reshape(-1, 1, 2)], False, (255, 200, 0), 1, cv2.LINE_AA)

    def save(self, path, max_bytes: int | None = MAX_GIF_BYTES) -> str:
        """Write the GIF atomically; one over ``max_bytes`` is re-encoded with fewer colours and, if still too
        big, every k-th frame (each frame shown k times as long), so a recording fits beside the docs (None: as is)."""
        import imageio.v3 as iio

        from sumo_bev.atomic import replacing

        path = Path(path)
        ms = int(round(1000 * self.dt * self.every))
        with replacing(path) as tmp:
            iio.imwrite(tmp, np.stack(self.frames), extension=path.suffix, duration=ms, loop=0)
            if max_bytes is not None and Path(tmp).stat().st_size > max_bytes:
                shrink_gif(self.frames, ms, tmp, max_bytes)
        return str(path)


def shrink_gif(frames, frame_ms: int, path, max_bytes: int) -> tuple[int, int]:
    """Write ``frames`` (H x W x 3 uint8) as a GIF at ``path`` of at most ``max_bytes`` if any of the tries fits:
    64, 32 colours, then every 2nd, 3rd, ... 8th frame. Returns (frame step, colours) of what was written."""
    from PIL import Image

    images = [Image.fromarray(np.asarray(f)) for f in frames]
    for step, colours in ((1, 64), (1, 32), (2, 32), (3, 32), (4, 32), (6, 32), (8, 32)):
        q = [im.quantize(colors=colours, method=Image.Quantize.MEDIANCUT, dither=Image.Dither.NONE)
             for im in images[::step]]
        q[0].save(path, format="GIF", save_all=True, append_images=q[1:], duration=frame_ms * step, loop=0,
                  optimize=True)
        if Path(path).stat().st_size <= max_bytes:
            break
    return step, colours
