"""The 14-bead marker layout, face metrics and normalisation maxima (design.md).

Indices are part of the protocol. Coordinates are image pixels, ``(x, y)``
with x to the right and y downwards; "left" is the side that appears on the
left of the camera image.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum

import numpy as np

LAYOUT_ID = 1  # "burford-blake-14": the only layout protocol v1 defines
N_MARKERS = 14


class Marker(IntEnum):
    """The 14 bead sites in layout order (the performer's left and right, L and R)."""

    FOREHEAD_L = 0
    FOREHEAD_R = 1
    BROW_L_OUTER = 2
    BROW_L_MIDDLE = 3
    BROW_L_INNER = 4
    BROW_R_INNER = 5
    BROW_R_MIDDLE = 6
    BROW_R_OUTER = 7
    CHEEK_L = 8
    CHEEK_R = 9
    MOUTH_L = 10
    MOUTH_R = 11
    LIP_TOP = 12
    LIP_BOTTOM = 13


MARKER_NAMES: tuple[str, ...] = tuple(m.name.lower() for m in Marker)
# What a person calls each bead on their own face. The camera sees the
# performer as another person does (webcams deliver unmirrored frames), so the
# image-left beads are on the performer's right. Messages to the user use
# these; wire, files and code keep the image-side indices above.
PERFORMER_NAMES: tuple[str, ...] = (
    "your right forehead",
    "your left forehead",
    "your right eyebrow, outer end",
    "your right eyebrow, middle",
    "your right eyebrow, inner end",
    "your left eyebrow, inner end",
    "your left eyebrow, middle",
    "your left eyebrow, outer end",
    "your right cheekbone",
    "your left cheekbone",
    "your right mouth corner",
    "your left mouth corner",
    "your top lip",
    "your bottom lip",
)
REFERENCE: tuple[int, ...] = (0, 1, 8, 9)
EXPRESSION: tuple[int, ...] = (2, 3, 4, 5, 6, 7, 10, 11, 12, 13)
# Reference quad in a consistent winding (forehead L, forehead R, cheek R, cheek L)
# so homographies between quads never fold.
REFERENCE_QUAD: tuple[int, ...] = (0, 1, 9, 8)
LEFT_BROW: tuple[int, ...] = (2, 3, 4)
RIGHT_BROW: tuple[int, ...] = (5, 6, 7)
MOUTH: tuple[int, ...] = (10, 11, 12, 13)
METRIC_NAMES: tuple[str, ...] = (
    "face_width",
    "face_height",
    "forehead_height",
    "mouth_width",
    "brow_separation",
)


# A typical neutral frontal face in a 640x480 image, (x, y) in layout order. Its
# proportions are the labelling template at calibration, the face FAP files
# without a facecast calibration play on, and the synthetic stream's neutral.
STANDARD_NEUTRAL = np.array(
    [
        [285, 150],
        [355, 150],  # forehead L, R
        [250, 195],
        [278, 186],
        [304, 192],  # left brow outer, middle, inner
        [336, 192],
        [362, 186],
        [390, 195],  # right brow inner, middle, outer
        [262, 262],
        [378, 262],  # cheekbones
        [290, 330],
        [350, 330],  # mouth corners
        [320, 318],
        [320, 344],  # top, bottom lip
    ],
    dtype=float,
)
STANDARD_NEUTRAL.setflags(write=False)  # shared: copy before changing it


# The bead groups as the performer names them, for "none near your mouth corners".
PERFORMER_GROUPS: tuple[tuple[tuple[int, ...], str], ...] = (
    ((0, 1), "your forehead"),
    ((2, 3, 4), "your right eyebrow"),
    ((5, 6, 7), "your left eyebrow"),
    ((8, 9), "your cheekbones"),
    ((10, 11), "your mouth corners"),
    ((12, 13), "your lips"),
)


def performer_name(marker: int) -> str:
    """The bead's name in the performer's own left/right terms, e.g. ``"your right cheekbone"``."""
    return PERFORMER_NAMES[int(marker)]


class DegenerateFace(ValueError):
    """Neutral positions whose metrics are zero or not finite: no normalisation possible."""


@dataclass(frozen=True, slots=True)
class FaceMetrics:
    """Face metrics of design.md, measured on a neutral frontal frame, in pixels."""

    face_width: float
    face_height: float
    forehead_height: float
    mouth_width: float
    brow_separation: float

    @classmethod
    def from_neutral(cls, neutral) -> FaceMetrics:
        """Measure the metrics of neutral marker positions.

        Parameters
        ----------
        neutral : array_like, shape (14, 2)
            Neutral ``(x, y)`` positions in layout order.

        Raises
        ------
        DegenerateFace
            If any metric is zero, negative or not finite.
        """
        p = np.asarray(neutral, dtype=float)
        if p.shape != (N_MARKERS, 2):
            raise DegenerateFace(f"neutral positions must have shape (14, 2), got {p.shape}")
        m = cls(
            face_width=abs(p[2, 0] - p[7, 0]),
            face_height=(abs(p[2, 1] - p[10, 1]) + abs(p[7, 1] - p[11, 1])) / 2,
            forehead_height=(abs(p[0, 1] - p[3, 1]) + abs(p[1, 1] - p[6, 1])) / 2,
            mouth_width=abs(p[10, 0] - p[11, 0]),
            brow_separation=abs(p[4, 0] - p[5, 0]),
        )
        bad = [n for n in METRIC_NAMES if not (np.isfinite(getattr(m, n)) and getattr(m, n) > 1e-6)]
        if bad:
            raise DegenerateFace(f"degenerate neutral face: {', '.join(bad)} is zero or not finite")
        if m.face_width <= m.mouth_width:
            raise DegenerateFace(
                f"degenerate neutral face: mouth width {m.mouth_width:.1f} px is not less "
                f"than face width {m.face_width:.1f} px (brow outers inside mouth corners?)"
            )
        return m

    def as_dict(self) -> dict[str, float]:
        """The metrics by name (:data:`METRIC_NAMES`), as the calibration packet carries them."""
        return {n: float(getattr(self, n)) for n in METRIC_NAMES}

    def maxima(self) -> np.ndarray:
        """Maximum displacements of design.md.

        Returns
        -------
        ndarray, shape (14, 2)
            ``(H max, V max)`` per marker; NaN for the reference markers.
        """
        out = np.full((N_MARKERS, 2), np.nan)
        mouth_corner = ((self.face_width - self.mouth_width) / 2, self.face_height / 3)
        lip = (self.mouth_width / 2, self.face_height / 3)
        brow = (self.brow_separation / 2, self.forehead_height / 3)
        out[[10, 11]] = mouth_corner
        out[[12, 13]] = lip
        out[list(LEFT_BROW + RIGHT_BROW)] = brow
        return out


def normalise(rectified, neutral, maxima) -> np.ndarray:
    """Expression parameters from rectified positions.

    Parameters
    ----------
    rectified, neutral : array_like, shape (14, 2)
        ``(x, y)`` positions; NaN rows for markers that are not known.
    maxima : array_like, shape (14, 2)
        From :meth:`FaceMetrics.maxima`.

    Returns
    -------
    ndarray, shape (14, 2)
        ``(h, v)`` in [-1, 1], positive right and down; NaN for reference
        markers and unknown ones.
    """
    d = np.asarray(rectified, float) - np.asarray(neutral, float)
    with np.errstate(invalid="ignore"):
        return np.clip(d / np.asarray(maxima, float), -1.0, 1.0)


def denormalise(params, neutral, maxima) -> np.ndarray:
    """Positions a model's neutral face takes for parameters (inverse of :func:`normalise`).

    NaN parameters (reference markers, missing markers) leave the neutral position.
    """
    p = np.nan_to_num(np.asarray(params, float), nan=0.0)
    m = np.nan_to_num(np.asarray(maxima, float), nan=0.0)
    return np.asarray(neutral, float) + p * m
