"""Frame pixels that encode their frame number, so a test can prove which frames were taken.

A frame is a grid of 4 x 6 black/white cells on a grey margin: cells 0-15 hold the frame
number (16 bits, most significant first), cells 16-19 a 4-bit tag (e.g. which camera view of
a stacked CARLA `rgb_full` image) and cells 20-23 the fixed sync pattern 1010, which a decoder
checks so that a wrong crop or a garbled frame is an error, not a wrong number. Cells are large
enough to survive JPEG at any usual quality, GIF palettes and resizing.
"""

from __future__ import annotations

import numpy as np

ROWS, COLS = 4, 6
NUMBER_BITS, TAG_BITS = 16, 4
SYNC = (1, 0, 1, 0)


def _bits(number: int, tag: int) -> list[int]:
    if not 0 <= number < 2**NUMBER_BITS:
        raise ValueError(f"frame number {number} does not fit in {NUMBER_BITS} bits")
    if not 0 <= tag < 2**TAG_BITS:
        raise ValueError(f"tag {tag} does not fit in {TAG_BITS} bits")
    num = [(number >> (NUMBER_BITS - 1 - i)) & 1 for i in range(NUMBER_BITS)]
    tg = [(tag >> (TAG_BITS - 1 - i)) & 1 for i in range(TAG_BITS)]
    return num + tg + list(SYNC)


def _cell_box(row: int, col: int, width: int, height: int) -> tuple[int, int, int, int]:
    """Pixel box (y0, y1, x0, x1) of a cell; the grid fills the image but for a 1/16 margin."""
    my, mx = height // 16, width // 16
    gh, gw = height - 2 * my, width - 2 * mx
    y0 = my + row * gh // ROWS
    y1 = my + (row + 1) * gh // ROWS
    x0 = mx + col * gw // COLS
    x1 = mx + (col + 1) * gw // COLS
    return y0, y1, x0, x1


def encode_frame(number: int, width: int, height: int, tag: int = 0) -> np.ndarray:
    """An RGB uint8 image of `height` x `width` whose cells spell `number` and `tag`."""
    if width < 2 * COLS * 2 or height < 2 * ROWS * 2:
        raise ValueError(f"frame {width}x{height} is too small to encode a number")
    img = np.full((height, width, 3), 128, dtype=np.uint8)
    for i, bit in enumerate(_bits(number, tag)):
        y0, y1, x0, x1 = _cell_box(i // COLS, i % COLS, width, height)
        img[y0:y1, x0:x1] = 255 if bit else 0
    return img


def decode_frame(image: np.ndarray) -> tuple[int, int]:
    """(number, tag) spelled by an image made by `encode_frame` (any size, RGB or grey).

    Raises ValueError when the sync cells do not read 1010 (not such a frame, or cropped wrong).
    """
    arr = np.asarray(image)
    if arr.ndim == 3:
        arr = arr[..., :3].mean(axis=2)
    height, width = arr.shape[:2]
    bits = []
    for i in range(ROWS * COLS):
        y0, y1, x0, x1 = _cell_box(i // COLS, i % COLS, width, height)
        cy0, cy1 = y0 + (y1 - y0) // 4, y1 - (y1 - y0) // 4
        cx0, cx1 = x0 + (x1 - x0) // 4, x1 - (x1 - x0) // 4
        bits.append(1 if arr[cy0:cy1, cx0:cx1].mean() > 127 else 0)
    if tuple(bits[NUMBER_BITS + TAG_BITS :]) != SYNC:
        raise ValueError("image does not carry an encoded frame number (sync cells differ)")
    number = int("".join(map(str, bits[:NUMBER_BITS])), 2)
    tag = int("".join(map(str, bits[NUMBER_BITS : NUMBER_BITS + TAG_BITS])), 2)
    return number, tag


def decode_jpeg(data: bytes) -> tuple[int, int]:
    """(number, tag) of encoded JPEG (or PNG) bytes."""
    import io

    from PIL import Image

    with Image.open(io.BytesIO(data)) as im:
        return decode_frame(np.asarray(im.convert("RGB")))
