"""Overcooked state to an RGB image (Pillow): clear shapes, no sprites.

Counters are grey, dispensers show their item's colour, pots show onion count and cooking
progress, agents are coloured discs with a nose pointing where they face and a dot for what
they hold.
"""

from __future__ import annotations

import numpy as np
from PIL import Image, ImageDraw

from readjax.envs.overcooked import core, layouts

FLOOR_RGB, COUNTER_RGB, LINE_RGB = (238, 232, 220), (150, 140, 128), (90, 84, 76)
ITEM_RGB = {core.ONION: (236, 196, 64), core.TOMATO: (214, 56, 48), core.DISH: (250, 250, 250)}
SOUP_RGB = (196, 112, 40)
AGENT_RGB = ((52, 110, 200), (60, 160, 80), (170, 80, 170), (200, 120, 40))
TERRAIN_RGB = {layouts.ONION_DISPENSER: ITEM_RGB[core.ONION], layouts.TOMATO_DISPENSER: ITEM_RGB[core.TOMATO],
               layouts.DISH_DISPENSER: (210, 210, 220), layouts.POT: (60, 60, 60), layouts.SERVING: (120, 190, 120)}
LABELS = {layouts.ONION_DISPENSER: "O", layouts.TOMATO_DISPENSER: "T", layouts.DISH_DISPENSER: "D",
          layouts.SERVING: "S"}


def _item(draw: ImageDraw.ImageDraw, code: int, cx: float, cy: float, r: float) -> None:
    if code == core.EMPTY:
        return
    fill = SOUP_RGB if core.is_soup(code) else ITEM_RGB[code]
    if code == core.DISH or core.is_soup(code):
        draw.ellipse([cx - r, cy - r, cx + r, cy + r], fill=ITEM_RGB[core.DISH], outline=LINE_RGB)
        r *= 0.65
    draw.ellipse([cx - r, cy - r, cx + r, cy + r], fill=fill, outline=LINE_RGB)


def render(env: core.Game, state, cell_px: int = 48) -> np.ndarray:
    """(height*cell_px, width*cell_px, 3) uint8 image of one (unbatched) state."""
    lay, ct = env.layout, env.params.cook_time
    pos, dirs, held = (np.asarray(x).tolist() for x in (state.pos, state.dir, state.held))
    objects, ticks = np.asarray(state.objects), np.asarray(state.cook_tick)
    img = Image.new("RGB", (lay.width * cell_px, lay.height * cell_px), FLOOR_RGB)
    draw = ImageDraw.Draw(img)
    for c in range(lay.n_cells):
        x, y = lay.xy(c)
        x0, y0 = x * cell_px, y * cell_px
        box = [x0, y0, x0 + cell_px - 1, y0 + cell_px - 1]
        t = int(lay.terrain[c])
        cx, cy = x0 + cell_px / 2, y0 + cell_px / 2
        if t == layouts.FLOOR:
            draw.rectangle(box, outline=(225, 218, 204))
            continue
        draw.rectangle(box, fill=COUNTER_RGB, outline=LINE_RGB)
        if t in TERRAIN_RGB:
            m = cell_px * 0.14
            draw.rectangle([box[0] + m, box[1] + m, box[2] - m, box[3] - m], fill=TERRAIN_RGB[t], outline=LINE_RGB)
        if t in LABELS:
            draw.text((x0 + 3, y0 + 2), LABELS[t], fill=(20, 20, 20))
        o = int(objects[c])
        if t == layouts.POT and core.is_soup(o):
            onions, _ = core.soup_ingredients(o)
            for k in range(onions):
                _item(draw, core.ONION, x0 + cell_px * (0.3 + 0.2 * k), cy, cell_px * 0.1)
            tick = int(ticks[c])
            if tick >= 0:  # progress bar, full and green when ready
                frac = min(tick / ct, 1.0)
                colour = (80, 200, 80) if tick >= ct else (230, 120, 40)
                draw.rectangle([x0 + 4, y0 + cell_px - 9, x0 + 4 + (cell_px - 8) * frac, y0 + cell_px - 4], fill=colour)
        elif o != core.EMPTY:
            _item(draw, o, cx, cy, cell_px * 0.22)
    for i, (c, d, h) in enumerate(zip(pos, dirs, held)):
        x, y = lay.xy(c)
        cx, cy, r = (x + 0.5) * cell_px, (y + 0.5) * cell_px, cell_px * 0.32
        draw.ellipse([cx - r, cy - r, cx + r, cy + r], fill=AGENT_RGB[i % len(AGENT_RGB)], outline=LINE_RGB)
        dx, dy = layouts.DIRECTIONS[d]
        tip = (cx + dx * r * 1.35, cy + dy * r * 1.35)
        side = (-dy * r * 0.5, dx * r * 0.5)
        base = (cx + dx * r * 0.7, cy + dy * r * 0.7)
        draw.polygon([tip, (base[0] + side[0], base[1] + side[1]), (base[0] - side[0], base[1] - side[1])],
                     fill=AGENT_RGB[i % len(AGENT_RGB)], outline=LINE_RGB)
        draw.text((cx - r * 0.9, cy - r * 0.9), str(i), fill=(255, 255, 255))
        _item(draw, h, cx + r * 0.35, cy + r * 0.35, cell_px * 0.12)
    return np.asarray(img)
