"""A contact sheet of the scenes: every road type x lighting (GEM) and every field (AgBot).

python -m explorer.scene.contact_sheet --out docs/contact_sheet.png
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

GEM_STATE = (12.0, 0.35, 0.06)  # a little left of centre, turned slightly left
AGBOT_STATE = (2.0, 0.05, 0.08)
TILE = 204  # AgBot tiles, pixels


def _label(image: np.ndarray, text: str) -> np.ndarray:
    import cv2

    out = image.copy()
    cv2.rectangle(out, (0, 0), (8 + 8 * len(text), 20), (0, 0, 0), thickness=-1)
    cv2.putText(out, text, (4, 15), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (255, 255, 255), 1, cv2.LINE_AA)
    return out


def contact_sheet() -> np.ndarray:
    """The sheet as an RGB uint8 array."""
    import cv2

    from explorer.scene import load_scene

    gem = load_scene("gem")
    road, light = gem.space.parameter("road"), gem.space.parameter("light")
    rows = []
    for r in road.values:
        tiles = [
            _label(gem.render(GEM_STATE, f"road={r},light={li}"), f"gem road={r} light={li}")
            for li in light.values
        ]
        rows.append(np.concatenate(tiles, axis=1))
    gem_block = np.concatenate(rows, axis=0)
    agbot = load_scene("agbot")
    fields = agbot.space.parameter("field").values
    tiles = []
    for f in fields:
        img = cv2.resize(
            agbot.render(AGBOT_STATE, f"field={f}"), (TILE, TILE), interpolation=cv2.INTER_AREA
        )
        tiles.append(_label(img, f"agbot {f}"))
    ag_block = np.concatenate(tiles, axis=1)
    width = max(gem_block.shape[1], ag_block.shape[1])

    def pad(block: np.ndarray) -> np.ndarray:
        extra = width - block.shape[1]
        return np.pad(
            block, ((0, 0), (extra // 2, extra - extra // 2), (0, 0)), constant_values=255
        )

    gap = np.full((6, width, 3), 255, dtype=np.uint8)
    return np.concatenate([pad(gem_block), gap, pad(ag_block)], axis=0)


def main(argv: list[str] | None = None) -> int:
    import cv2

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="docs/contact_sheet.png")
    args = parser.parse_args(argv)
    sheet = contact_sheet()
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(out), sheet[:, :, ::-1], [cv2.IMWRITE_PNG_COMPRESSION, 9])
    print(f"wrote {out} ({sheet.shape[1]}x{sheet.shape[0]})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
