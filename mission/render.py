"""Pictures of one mission, to look at an episode: an RGB array (numpy only) or text.

Both draw the same things (docs/peers.md, "Rendering"): the grid with the base station,
every task (its remaining units; done tasks in green), every drone (a coloured disc, or
a letter A, B, ... in text) and every battery (a bar per drone with a tick at the energy
it needs to fly home). Cells are (x, y) with y growing down (mission.grid), so x is the
image column and y the image row.
"""
from __future__ import annotations

import numpy as np

from .scenario import Scenario

_BG, _LINE, _BASE = (245, 245, 240), (190, 190, 185), (70, 110, 200)
_TASK, _DONE, _EMPTY_BAR = (235, 150, 40), (80, 170, 90), (215, 215, 210)
_LOW, _RESERVE_TICK = (210, 60, 50), (20, 20, 20)
#: drone colours (tab10-like), reused cyclically beyond ten drones
_DRONES = np.array([(31, 119, 180), (214, 39, 40), (148, 103, 189), (23, 190, 207), (140, 86, 75),
                    (227, 119, 194), (127, 127, 127), (188, 189, 34), (44, 160, 44), (255, 127, 14)], np.uint8)
#: the 3x5 pixel digits 0-9, row by row, for task units left
_DIGITS = ["111101101101111", "010110010010111", "111001111100111", "111001111001111", "101101111001001",
           "111100111001111", "111100111101111", "111001001001001", "111101111101111", "111101111001111"]


def _digit_mask(d: int, scale: int) -> np.ndarray:
    m = np.array([c == "1" for c in _DIGITS[d]], bool).reshape(5, 3)
    return np.kron(m, np.ones((scale, scale), bool))


def _draw_number(img: np.ndarray, n: int, cy: int, cx: int, scale: int, colour) -> None:
    text = str(n)
    w = len(text) * 4 * scale - scale
    x0, y0 = cx - w // 2, cy - 5 * scale // 2
    for i, ch in enumerate(text):
        m = _digit_mask(int(ch), scale)
        ys, xs = np.nonzero(m)
        img[y0 + ys, x0 + i * 4 * scale + xs] = colour


def rgb_frame(s: Scenario, drone_xy: np.ndarray, battery: np.ndarray, task_xy: np.ndarray, remaining: np.ndarray,
              cell_px: int = 48) -> np.ndarray:
    """One frame, (H, W, 3) uint8: the G x G grid on top, one battery bar per drone below."""
    G, K = s.grid_size, s.n_drones
    bar_h, gap = max(6, cell_px // 6), max(2, cell_px // 16)
    H, W = G * cell_px + K * (bar_h + gap) + gap, G * cell_px
    img = np.empty((H, W, 3), np.uint8)
    img[:] = _BG
    bx, by = s.base_xy
    img[by * cell_px:(by + 1) * cell_px, bx * cell_px:(bx + 1) * cell_px] = _BASE
    pad, scale = cell_px // 8, max(1, cell_px // 16)
    for (x, y), left in zip(np.asarray(task_xy), np.asarray(remaining)):
        y0, x0 = y * cell_px + pad, x * cell_px + pad
        img[y0:y0 + cell_px - 2 * pad, x0:x0 + cell_px - 2 * pad] = _DONE if left == 0 else _TASK
        if left > 0:
            _draw_number(img, int(left), y * cell_px + cell_px // 2, x * cell_px + cell_px // 2, scale, (255, 255, 255))
    img[np.arange(0, G * cell_px, cell_px), :] = _LINE  # grid lines
    img[:G * cell_px, np.arange(0, W, cell_px)] = _LINE
    # drones: discs on a 2 x 2 sub-grid of their cell, so drones sharing a cell stay visible
    r = cell_px // 5
    yy, xx = np.mgrid[-r:r + 1, -r:r + 1]
    disc = yy ** 2 + xx ** 2 <= r * r
    for k, (x, y) in enumerate(np.asarray(drone_xy)):
        sub = k % 4
        cy = y * cell_px + cell_px // 4 + (sub // 2) * cell_px // 2
        cx = x * cell_px + cell_px // 4 + (sub % 2) * cell_px // 2
        ys, xs = np.nonzero(disc)
        img[cy - r + ys, cx - r + xs] = _DRONES[k % len(_DRONES)]
    # batteries: filled share of the launch battery; the tick marks what flying home costs
    need = s.return_energy_table[np.asarray(drone_xy)[:, 0] * G + np.asarray(drone_xy)[:, 1]]
    for k in range(K):
        y0 = G * cell_px + gap + k * (bar_h + gap)
        img[y0:y0 + bar_h, :] = _EMPTY_BAR
        frac = float(np.clip(battery[k] / s.battery, 0.0, 1.0))
        colour = _DRONES[k % len(_DRONES)] if battery[k] >= need[k] else _LOW
        img[y0:y0 + bar_h, :int(round(frac * W))] = colour
        tick = min(W - 1, int(round(float(np.clip(need[k] / s.battery, 0, 1)) * W)))
        img[y0:y0 + bar_h, tick] = _RESERVE_TICK
    return img


def ansi_frame(s: Scenario, drone_xy: np.ndarray, battery: np.ndarray, task_xy: np.ndarray, remaining: np.ndarray,
               t: int) -> str:
    """One frame as text: ``#`` base, digits = task units left (``*`` done), drones ``A``, ``B``... on top."""
    G = s.grid_size
    cells = [["." for _ in range(G)] for _ in range(G)]
    bx, by = s.base_xy
    cells[by][bx] = "#"
    for (x, y), left in zip(np.asarray(task_xy), np.asarray(remaining)):
        cells[y][x] = "*" if left == 0 else (str(int(left)) if left < 10 else "+")
    here: dict[tuple[int, int], str] = {}
    for k, (x, y) in enumerate(np.asarray(drone_xy)):
        here[(int(x), int(y))] = here.get((int(x), int(y)), "") + _drone_name(k)
    width = max([1] + [len(v) for v in here.values()])
    rows = []
    for y in range(G):
        rows.append(" ".join(here.get((x, y), cells[y][x]).ljust(width) for x in range(G)))
    need = s.return_energy_table[np.asarray(drone_xy)[:, 0] * G + np.asarray(drone_xy)[:, 1]]
    rows.append(f"step {t}/{s.max_steps}, task units left {int(np.sum(remaining))}")
    for k in range(s.n_drones):
        low = "  below return energy" if battery[k] < need[k] else ""
        rows.append(f"{_drone_name(k)}: battery {battery[k]:7.1f} / {s.battery:g}, return {need[k]:6.1f}{low}")
    return "\n".join(rows) + "\n"


def _drone_name(k: int) -> str:
    """A, B, ..., Z, then a, b, ... (more than 52 drones repeat)."""
    letters = "ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz"
    return letters[k % len(letters)]
