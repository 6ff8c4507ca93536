"""A sample portrait we may redistribute: scikit-image's ``astronaut`` (NASA, public domain),
cropped to the head and shoulders."""
from __future__ import annotations

import numpy as np

from toonface.types import LoadedImage

SAMPLE_NAME = "<sample: scikit-image astronaut (NASA, public domain)>"


def sample_portrait(size: int = 512) -> LoadedImage:
    """The astronaut photo cropped around the face and resized to ``size`` x ``size``."""
    import cv2
    from skimage import data

    img = data.astronaut()[10:266, 90:346]
    img = cv2.resize(img, (size, size), interpolation=cv2.INTER_CUBIC if size > 256 else cv2.INTER_AREA)
    return LoadedImage(np.ascontiguousarray(img), SAMPLE_NAME, (size, size))
