"""Contact-sheet PNG of a dataset: RGB views and semantic masks of a few scenes."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from PIL import Image, ImageDraw

from snerl.envs.semantics import palette
from snerl.store import Dataset

LABEL_H = 14


def pick_scenes(ds: Dataset, count: int) -> list[tuple[int, int]]:
    """``count`` (episode, step) pairs spread evenly over the dataset."""
    pairs = [(e, s) for e, sh in enumerate(ds.shards) for s in range(int(sh["scenes"]))]
    if not pairs:
        raise ValueError(f"{ds.root}: no scenes to preview")
    idx = np.linspace(0, len(pairs) - 1, min(count, len(pairs))).round().astype(int)
    return [pairs[i] for i in idx]


def contact_sheet(root, out, scenes: int = 4, tile: int = 128) -> Path:
    """Write a PNG: one row per scene, V RGB tiles then V palette-coloured masks, a legend.

    Tiles are scaled (nearest neighbour) to ``tile`` pixels high. Returns the PNG path.
    """
    ds = Dataset(root)
    colours = palette(len(ds.classes))
    rows, cache = [], {}
    for e, s in pick_scenes(ds, scenes):
        if e not in cache:
            cache.clear()
            cache[e] = ds.episode(e)
        rows.append(_scene_row(cache[e], s, colours, tile, f"episode {e} step {s}", ds))
    sheet = _stack([*rows, _legend(ds.classes, colours, rows[0].width)])
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    sheet.save(out)
    return out


def _scene_row(t: dict, s: int, colours, tile: int, label: str, ds: Dataset) -> Image.Image:
    rgb = t["rgb"][s]  # [V,H,W,3]
    tiles = [_scale(v, tile) for v in rgb]
    if "semantic" in t:
        tiles += [_scale(colours[m], tile) for m in t["semantic"][s]]
    width = sum(x.width for x in tiles) + 2 * (len(tiles) - 1)
    row = Image.new("RGB", (width, tile + LABEL_H), (40, 40, 40))
    draw = ImageDraw.Draw(row)
    names = ds.meta["cameras"]["names"]
    draw.text((2, 1), f"{label}   views: {', '.join(names)}   (RGB | semantic)",
              fill=(230, 230, 230))
    x = 0
    for im in tiles:
        row.paste(im, (x, LABEL_H))
        x += im.width + 2
    return row


def _legend(classes, colours, width: int) -> Image.Image:
    img = Image.new("RGB", (width, 20), (40, 40, 40))
    draw = ImageDraw.Draw(img)
    x = 4
    for i, name in enumerate(classes):
        draw.rectangle([x, 4, x + 12, 16], fill=tuple(int(c) for c in colours[i]),
                       outline=(0, 0, 0))
        draw.text((x + 16, 4), f"{i} {name}", fill=(230, 230, 230))
        x += 24 + 7 * len(f"{i} {name}")
    return img


def _scale(image: np.ndarray, tile: int) -> Image.Image:
    im = Image.fromarray(np.ascontiguousarray(image))
    factor = tile / im.height
    return im.resize((max(1, round(im.width * factor)), tile), Image.NEAREST)


def _stack(images: list[Image.Image]) -> Image.Image:
    width = max(im.width for im in images)
    sheet = Image.new("RGB", (width, sum(im.height for im in images)), (40, 40, 40))
    y = 0
    for im in images:
        sheet.paste(im, (0, y))
        y += im.height
    return sheet
