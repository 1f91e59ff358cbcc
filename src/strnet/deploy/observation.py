"""Camera frames -> model input arrays (docs/design.md, "Data and labels" and "Deployment").

`prepare_frame` accepts a PIL image, an (H, W, 3) uint8 RGB array or encoded bytes / a path, and
returns the (3, height, width) float32 ImageNet-normalised array the encoders take. It needs only
NumPy and Pillow (the onnxruntime backend runs without PyTorch).

Two resize rules (`CROPS`):
- "4:3" (strnet's default): the training crop, `strnet.data.image.preprocess_image` (largest centred
  4:3 window, then a bicubic resize), so that deployment sees frames as the model was trained on them;
- "none": a bicubic resize of the whole frame, as the reference `navigate.py` and NavDP's baseline
  servers deploy (their `transform_images(..., center_crop=False)`); `strnet serve` uses it by default.
"""

from __future__ import annotations

import os
from typing import Any, Sequence

import numpy as np

from strnet.data.image import IMAGENET_MEAN, IMAGENET_STD, decode_image, preprocess_image

CROPS = ("4:3", "none")
_MEAN = np.asarray(IMAGENET_MEAN, dtype=np.float32).reshape(3, 1, 1)
_STD = np.asarray(IMAGENET_STD, dtype=np.float32).reshape(3, 1, 1)


def to_rgb_array(image: Any, source: str | None = None) -> np.ndarray:
    """A PIL image, (H, W, 3) uint8 array, encoded bytes or a file path -> (H, W, 3) uint8 RGB."""
    if isinstance(image, (bytes, bytearray, memoryview, str, os.PathLike)):
        image = decode_image(image, source)
    if isinstance(image, np.ndarray):
        if image.dtype != np.uint8 or image.ndim != 3 or image.shape[2] != 3:
            raise ValueError(f"{source or 'frame'}: expected an (H, W, 3) uint8 RGB array, got {image.shape} {image.dtype}")
        return image
    if hasattr(image, "convert"):
        return np.asarray(image.convert("RGB"), dtype=np.uint8)
    raise ValueError(f"{source or 'frame'}: cannot use a {type(image).__name__} as an image")


def normalize(rgb: np.ndarray) -> np.ndarray:
    """(H, W, 3) uint8 -> (3, H, W) float32, scaled to [0, 1] then ImageNet mean/std."""
    chw = np.ascontiguousarray(rgb.transpose(2, 0, 1)).astype(np.float32) / np.float32(255.0)
    return (chw - _MEAN) / _STD


def resize_frame(rgb: np.ndarray, image_size: Sequence[int], crop: str = "4:3") -> np.ndarray:
    """(H, W, 3) uint8 -> (height, width, 3) uint8 by the `crop` rule; image_size is (width, height)."""
    if crop == "4:3":
        return preprocess_image(rgb, image_size)
    if crop != "none":
        raise ValueError(f"crop={crop!r} is not one of {CROPS}")
    from PIL import Image

    width, height = (int(v) for v in image_size)
    if rgb.shape[:2] == (height, width):
        return rgb
    return np.asarray(Image.fromarray(rgb).resize((width, height), Image.Resampling.BICUBIC), dtype=np.uint8)


def prepare_frame(image: Any, image_size: Sequence[int], source: str | None = None, crop: str = "4:3") -> np.ndarray:
    """Any camera image -> (3, height, width) float32 model input; image_size is (width, height)."""
    return normalize(resize_frame(to_rgb_array(image, source), image_size, crop))
