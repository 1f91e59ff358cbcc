"""Image preprocessing shared by training and deployment (docs/design.md, "Data and labels").

One function, `preprocess_image`, turns any camera image into the model's input size: centre-crop to
4:3, then resize to `image_size = (width, height)` with bicubic filtering (PIL's default, as the
reference trains with). Deployment must call the same function.

Reference defect fixed here: the reference crops with torchvision's `center_crop` to `(h, h * 4/3)`
whenever `w > h`, which *pads with black* when the image is narrower than 4:3 (for example 5:4), and its
deployment code crops differently again. Here the crop is always the largest centred 4:3 window inside
the image, and the one function serves both sides.

Decoding is strict: a truncated or corrupt JPEG raises an error naming its source, never a grey or
zero image.
"""

from __future__ import annotations

import io
import os
from typing import Sequence

import numpy as np

ASPECT_RATIO = 4.0 / 3.0
IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)


def crop_box(width: int, height: int, aspect_ratio: float = ASPECT_RATIO) -> tuple[int, int, int, int]:
    """(left, top, right, bottom) of the largest centred window of the given aspect ratio (w / h)."""
    if width <= 0 or height <= 0:
        raise ValueError(f"image size must be positive, got {width}x{height}")
    if width / height > aspect_ratio:
        crop_w, crop_h = min(width, int(height * aspect_ratio)), height
    else:
        crop_w, crop_h = width, min(height, int(width / aspect_ratio))
    # Rounded like torchvision's center_crop so crops match the reference where it did not pad.
    left = int(round((width - crop_w) / 2.0))
    top = int(round((height - crop_h) / 2.0))
    return left, top, left + crop_w, top + crop_h


def decode_image(data: bytes | os.PathLike | str, source: str | None = None):
    """Decode an encoded image (bytes or a file path) fully into an RGB PIL image.

    Raises:
        ValueError naming `source` (or the path) when the data is missing, truncated or not an image.
    """
    from PIL import Image, UnidentifiedImageError

    if isinstance(data, (bytes, bytearray, memoryview)):
        label = source or "<image bytes>"
        handle = io.BytesIO(bytes(data))
    else:
        label = source or str(data)
        if not os.path.isfile(data):
            raise FileNotFoundError(f"{label}: frame file is missing")
        handle = open(data, "rb")
    try:
        with handle:
            image = Image.open(handle)
            image.load()  # forces a full decode: truncation is detected here, not later
    except (OSError, UnidentifiedImageError, SyntaxError) as error:
        raise ValueError(f"{label}: cannot decode image ({error})") from error
    if image.mode != "RGB":
        image = image.convert("RGB")
    return image


def preprocess_image(image, image_size: Sequence[int]) -> np.ndarray:
    """Centre-crop a PIL image to 4:3 and resize it.

    Args:
        image: a PIL image (any mode) or an (H, W, 3) uint8 array.
        image_size: (width, height) of the output.

    Returns:
        (height, width, 3) uint8 RGB array.
    """
    from PIL import Image

    if isinstance(image, np.ndarray):
        image = Image.fromarray(image)
    if image.mode != "RGB":
        image = image.convert("RGB")
    width, height = (int(v) for v in image_size)
    image = image.crop(crop_box(*image.size))
    if image.size != (width, height):
        image = image.resize((width, height), Image.Resampling.BICUBIC)
    return np.asarray(image, dtype=np.uint8)


def load_frame(data: bytes | os.PathLike | str, image_size: Sequence[int], source: str | None = None) -> np.ndarray:
    """Decode and preprocess one frame: -> (height, width, 3) uint8."""
    return preprocess_image(decode_image(data, source), image_size)


def frames_to_tensor(frames: np.ndarray, normalize: bool = True):
    """Stack uint8 frames into the model's channel layout.

    Args:
        frames: (K, H, W, 3) uint8, oldest first.
        normalize: apply ImageNet mean/std after scaling to [0, 1].

    Returns:
        float32 torch tensor (3 * K, H, W), frame k in channels 3k..3k+2.
    """
    import torch

    frames = np.asarray(frames)
    if frames.ndim != 4 or frames.shape[-1] != 3 or frames.dtype != np.uint8:
        raise ValueError(f"frames_to_tensor expects (K, H, W, 3) uint8, got {frames.shape} {frames.dtype}")
    # NumPy, single-threaded: torch's intra-op threads only add contention on tensors this small.
    scaled = frames.astype(np.float32) * np.float32(1.0 / 255.0)
    if normalize:
        scaled -= np.asarray(IMAGENET_MEAN, dtype=np.float32)
        scaled /= np.asarray(IMAGENET_STD, dtype=np.float32)
    k, h, w, _ = frames.shape
    return torch.from_numpy(np.ascontiguousarray(scaled.transpose(0, 3, 1, 2)).reshape(k * 3, h, w))
