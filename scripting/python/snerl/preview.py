"""Contact-sheet PNG of a dataset: RGB views and semantic masks of a few scenes.

When the dataset has teacher features, each row also shows every view's features projected on
their first 3 principal components (fitted over all shown scenes together, so colours compare
across tiles), each component min-max scaled to [0, 255] and shown as RGB.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from PIL import Image, ImageDraw

from snerl.envs.semantics import palette
from snerl.store import Dataset
from snerl.errors import InputError

LABEL_H = 14


def pick_scenes(ds: Dataset, count: int) -> list[tuple[int, int]]:
    """``count`` (episode, step) pairs spread evenly over the dataset."""
    pairs = [(e, s) for e, sh in enumerate(ds.shards) for s in range(int(sh["scenes"]))]
    if not pairs:
        raise InputError(f"{ds.root}: no scenes to preview")
    idx = np.linspace(0, len(pairs) - 1, min(count, len(pairs))).round().astype(int)
    return [pairs[i] for i in idx]


def contact_sheet(root, out, scenes: int = 4, tile: int = 128) -> Path:
    """Write a PNG: one row per scene, V RGB tiles then V palette-coloured masks, a legend.

    With teacher features, each row gets V more tiles (the features' first 3 principal
    components as RGB) and the legend a line naming the teacher. Tiles are scaled (nearest
    neighbour) to ``tile`` pixels high. Returns the PNG path.
    """
    ds = Dataset(root)
    colours = palette(len(ds.classes))
    scenes_t, cache = [], {}
    for e, s in pick_scenes(ds, scenes):
        if e not in cache:
            cache.clear()
            cache[e] = ds.episode(e)
        t = cache[e]
        scene = {k: t[k][s] for k in ("rgb", "semantic", "features") if k in t}
        scenes_t.append((scene, f"episode {e} step {s}"))
    info = ds.meta.get("features")
    pca = None
    if info and all("features" in sc for sc, _ in scenes_t):
        pca = feature_pca(np.stack([sc["features"] for sc, _ in scenes_t]))
        for i, (sc, _) in enumerate(scenes_t):
            sc["pca"] = pca[i]
    rows = [_scene_row(sc, colours, tile, label, ds) for sc, label in scenes_t]
    legend = [_legend(ds.classes, colours, rows[0].width)]
    if pca is not None:
        f = scenes_t[0][0]["features"]
        gh, gw, c = f.shape[-3:]
        legend.append(_text_line(f"features: PCA of {info.get('teacher', '?')} "
                                 f"({c} channels, grid {gh}x{gw})", rows[0].width))
    sheet = _stack([*rows, *legend])
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    sheet.save(out)
    return out


def feature_pca(features: np.ndarray, max_samples: int = 20000, seed: int = 0) -> np.ndarray:
    """``features`` [..., Gh, Gw, C] -> uint8 [..., Gh, Gw, 3]: the first 3 principal components.

    The components are fitted (SVD of the centred vectors, on at most ``max_samples`` of them)
    over all of ``features`` together; each is min-max scaled to [0, 255] over all of it.
    Fewer than 3 channels (or a rank below 3) leave the missing components at 0.
    """
    x = np.asarray(features, np.float32).reshape(-1, features.shape[-1])
    x = np.nan_to_num(x)
    mean = x.mean(axis=0)
    sample = x
    if len(x) > max_samples:
        sample = x[np.random.default_rng(seed).choice(len(x), max_samples, replace=False)]
    _, _, vt = np.linalg.svd(sample - mean, full_matrices=False)
    proj = (x - mean) @ vt[:3].T
    out = np.zeros((len(x), 3), np.float32)
    lo, hi = proj.min(axis=0), proj.max(axis=0)
    span = hi - lo
    ok = span > 1e-12 * max(1.0, float(np.abs(proj).max(initial=0.0)))
    out[:, :proj.shape[1]][:, ok] = (proj[:, ok] - lo[ok]) / span[ok] * 255.0
    return out.round().astype(np.uint8).reshape(*features.shape[:-1], 3)


def _scene_row(t: dict, colours, tile: int, label: str, ds: Dataset) -> Image.Image:
    rgb = t["rgb"]  # [V,H,W,3]
    tiles = [_scale(v, tile) for v in rgb]
    parts = ["RGB", "semantic"]
    if "semantic" in t:
        tiles += [_scale(colours[m], tile) for m in t["semantic"]]
    if "pca" in t:  # [V,Gh,Gw,3], shown at the size of that view's RGB tile
        tiles += [_scale(p, tile).resize(tiles[v].size, Image.NEAREST)
                  for v, p in enumerate(t["pca"])]
        parts.append("features (PCA)")
    width = sum(x.width for x in tiles) + 2 * (len(tiles) - 1)
    row = Image.new("RGB", (width, tile + LABEL_H), (40, 40, 40))
    draw = ImageDraw.Draw(row)
    names = ds.meta["cameras"]["names"]
    draw.text((2, 1), f"{label}   views: {', '.join(names)}   ({' | '.join(parts)})",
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


def _text_line(text: str, width: int) -> Image.Image:
    img = Image.new("RGB", (width, 16), (40, 40, 40))
    ImageDraw.Draw(img).text((4, 2), text, fill=(230, 230, 230))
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
