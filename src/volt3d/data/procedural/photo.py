"""Photo cameras and the procedural photo split (``volt3d data generate --cameras photo``).

R2N2's renders all look down from 25–30° through one lens at one distance range. A photo is taken from
anywhere: from the object's own height to well above it, close with a wide lens or far with a long one.
The photo cameras draw, per view:

- azimuth U[0, 360), elevation U[0, 60) (``ELEVATION``);
- a field of view U[25, 65)° (``FOV``: from a short telephoto to a phone's main camera), written as an
  integer in the metadata's fov column, which here is the lens the view was rendered with (R2N2's
  column says 25 and means nothing, ``volt3d.data.camera``);
- a distance for which ``distance * tan(fov / 2)`` is U[0.55, 0.85) (``REACH``; R2N2's views are at
  0.52–0.76 of the same), so that the object neither leaves the frame nor shrinks to a few pixels.
  Close views with wide lenses show the perspective of a photo taken close.

Each object of a photo-camera root holds, beside the usual files:

- ``rendering/NN.png``: the view framed as ``volt3d reconstruct`` frames a photo
  (:func:`volt3d.data.framing.frame_object`), so a model trains on what a framed photo gives it. The
  metadata line is the camera of the render before framing;
- ``photos/NN.jpg``: the same view in a procedural scene (:mod:`.clutter`: a room, the ground,
  collages; other procedural objects beside it; a ground shadow; light; JPEG), 256², no alpha;
- ``photos/NN_mask.png``: the object's coverage in that photo (8-bit), the ground truth of a segmenter.

Every view has voxels behind it, so the photos are an evaluation with ground truth
(``volt3d.photos``, docs/photos.md).
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
from PIL import Image

from volt3d.data.camera import DISTANCE_UNIT, camera_from_metadata
from volt3d.data.framing import frame_object

from . import clutter
from .render import render_shape
from .shapes import FAMILIES, build_shape

ELEVATION = (0.0, 60.0)
FOV = (25.0, 65.0)
REACH = (0.55, 0.85)
PHOTO_SIZE = 256
PHOTO_FILL = (0.4, 0.6)  # the object's longest side over the photo's side: "about half the frame"
JPEG_QUALITY = (70, 96)


def sample_photo_views(rng: np.random.Generator, views: int) -> np.ndarray:
    """(views, 5) metadata rows of photo cameras: azimuth, elevation, 0, distance ratio, fov (degrees)."""
    az = rng.uniform(0.0, 360.0, views)
    el = rng.uniform(*ELEVATION, views)
    fov = np.round(rng.uniform(*FOV, views))
    reach = rng.uniform(*REACH, views)
    dr = reach / np.tan(np.deg2rad(fov) / 2) / DISTANCE_UNIT
    return np.stack([az, el, np.zeros(views), dr, fov], axis=1)


def photo_camera(row: np.ndarray, image_size: int = 137):
    """The camera of one photo-camera metadata row: R2N2's pose convention, the row's own lens."""
    cam = camera_from_metadata(*row, image_size=image_size)
    f = image_size / 2 / np.tan(np.deg2rad(row[4]) / 2)
    K = cam.K.copy()
    K[0, 0] = K[1, 1] = f
    return dataclasses.replace(cam, K=K)


def frame_views(images: np.ndarray) -> np.ndarray:
    """Renders (V, S, S, 4) framed as the user's path frames a photo (same shape)."""
    return np.stack([frame_object(im, size=im.shape[0]) for im in images])


def distractor_views(renderer, rng: np.random.Generator, shapes: str, materials: str,
                     n: int = 8) -> np.ndarray:
    """``n`` framed photo-camera views of one other procedural object (a random category), the clutter of
    an object's scenes."""
    other = str(rng.choice(list(FAMILIES)))
    extra = () if materials == "v1" else (materials, rng)
    shape = build_shape(other, rng, shapes, *extra)
    rows = sample_photo_views(rng, n)
    return frame_views(render_shape(renderer, shape, [photo_camera(r) for r in rows]))


def write_photos(folder: Path, views: np.ndarray, distractors: np.ndarray, rng: np.random.Generator) -> None:
    """``photos/NN.jpg`` and ``photos/NN_mask.png`` for each framed view (uint8 (V, S, S, 4)) under
    ``folder``, each in its own scene with two of ``distractors`` (RGBA renders of other objects)."""
    folder.mkdir(parents=True, exist_ok=True)
    for v, view in enumerate(views):
        others = [distractors[int(i)] for i in rng.choice(len(distractors), 2, replace=False)]
        rgb, cover = clutter.compose(view, rng, PHOTO_SIZE, others, fill=PHOTO_FILL)
        Image.fromarray(rgb, "RGB").save(folder / f"{v:02d}.jpg", quality=int(rng.integers(*JPEG_QUALITY)))
        Image.fromarray((cover * 255 + 0.5).astype(np.uint8), "L").save(folder / f"{v:02d}_mask.png")
