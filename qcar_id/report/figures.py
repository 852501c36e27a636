"""Compact PNGs for the committed report.

The plotting functions write full-colour RGBA PNGs; a report's figures are
line plots on white with a few dozen distinct colours plus their
anti-aliasing, so a 256-colour palette keeps them visually identical at a
third of the size (and the HTML, which embeds them, shrinks alike).
"""

from __future__ import annotations

from pathlib import Path

__all__ = ["compact_png"]


def compact_png(path: str | Path, *, colors: int = 256) -> Path:
    """Rewrite a PNG in place as an optimised palette PNG (deterministic).

    Parameters
    ----------
    path : str or Path
        The PNG (a figure in the report's scratch folder).
    colors : int
        Palette size, at most 256.

    Returns
    -------
    Path
        ``path``.
    """
    from PIL import Image

    path = Path(path)
    with Image.open(path) as im:
        im.load()
    if im.mode in ("RGBA", "LA") or "transparency" in im.info:
        # figures are opaque, but flatten onto white rather than trust it
        rgba = im.convert("RGBA")
        flat = Image.new("RGB", rgba.size, (255, 255, 255))
        flat.paste(rgba, mask=rgba.getchannel("A"))
    else:
        flat = im.convert("RGB")
    pal = flat.quantize(colors=colors, method=Image.Quantize.MEDIANCUT, dither=Image.Dither.NONE)
    pal.save(path, format="PNG", optimize=True)
    return path
