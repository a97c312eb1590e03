"""Where the 14 bead sites lie on adult faces: a generative model of the population.

One face is a set of proportions (in units of the brow-outer width ``W``, the
layout's face width), a depth profile, a mildly expressive "neutral", beads
stuck on a little off their sites, and a head pose. The ranges come from
published adult anthropometry (Farkas's norms: biocular width ex-ex 86-93 mm,
mouth width ch-ch 48-56 mm, upper face height n-sto 68-78 mm, each with an SD of
3-5 mm, and wider across groups and sexes), widened to cover adults of every
group, and from how people hold a "neutral" face in front of a webcam (+/-20
degrees of yaw and pitch, +/-30 degrees of roll, a slight smile, raised brows,
a mouth a little open).

Used twice: the synthetic population (tests and evaluation draw faces from it)
and the labeller's shape model (calibration learns the mean shape and its
spread from many faces drawn here, so it accepts what adults look like and
nothing else).

Coordinates: head frame, x to the image right, y down, z towards the camera
(protrusion), origin at the midpoint of the brow outers; units of ``W``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from protocol.layout import N_MARKERS

# Proportions: (mean, SD) in units of W, truncated at TRUNCATE SDs. The SDs are
# the population spread across adults of all groups, not one group's.
TRUNCATE = 2.5
PROPORTIONS = {
    "brow_inner_x": (0.135, 0.03),  # half the inter-brow distance (brow heads 20-34 mm apart)
    "brow_inner_y": (-0.06, 0.03),  # brow heads above the line through the brow tails
    "brow_middle_f": (0.52, 0.07),  # middle bead's place from head (0) to tail (1)
    "brow_middle_y": (-0.10, 0.03),  # the arch
    "forehead_x": (0.29, 0.045),
    "forehead_gap": (0.22, 0.035),  # forehead beads 13-31 mm above the brow middles
    "cheek_x": (0.46, 0.04),
    "cheek_y": (0.32, 0.08),  # cheekbones 0.12-0.52 W below the brows
    "mouth_x": (0.245, 0.03),  # half the mouth width (ch-ch 42-62 mm)
    "mouth_y": (0.77, 0.075),  # brow line to mouth corners (n-sto + brow height)
    "lip_top": (0.065, 0.016),  # top lip bead above the corners' line
    "lip_bottom": (0.09, 0.02),  # bottom lip bead below it
}
# Protrusion towards the camera (units of W) of each site against the brow tails.
DEPTH = np.array([0.10, 0.10, 0.0, 0.06, 0.12, 0.12, 0.06, 0.0, 0.08, 0.08, 0.10, 0.10, 0.24, 0.22])
DEPTH_SD = 0.03

# A mildly expressive neutral: amounts in [0, 1] (brow raise in [-0.5, 1]).
SMILE = (0.05, 0.05)  # corners out, up (W) at full smile
OPEN = (0.07, 0.16, 0.03)  # top lip up, bottom lip down, corners in (W) at fully open
RAISE = 0.05  # brows up (W) at full raise, forehead a third of it

MIN_GAP = 0.075  # beads (about 0.06 W across) never touch
PLACEMENT = 0.027  # beads up to 2 % of the face's full width (1.35 W) off their sites


@dataclass(frozen=True)
class PoseRange:
    """Head pose at calibration, degrees: uniform in +/- each."""

    yaw: float = 20.0
    pitch: float = 20.0
    roll: float = 30.0


@dataclass(frozen=True)
class Faces:
    """Faces drawn from the population.

    Attributes
    ----------
    sites : ndarray, shape (n, 14, 3)
        Bead centres in the head frame (units of W), layout order, with expression and
        placement error, before the pose.
    pose : ndarray, shape (n, 3)
        Yaw, pitch, roll, degrees (conventions of :func:`rotation`).
    expression : ndarray, shape (n, 3)
        Smile, mouth open, brow raise amounts.
    """

    sites: np.ndarray
    pose: np.ndarray
    expression: np.ndarray

    def __len__(self):
        return len(self.sites)


def _truncnorm(rng, mean, sd, n):
    z = rng.standard_normal(n)
    bad = np.abs(z) > TRUNCATE
    while bad.any():
        z[bad] = rng.standard_normal(int(bad.sum()))
        bad = np.abs(z) > TRUNCATE
    return mean + sd * z


def sample(
    rng: np.random.Generator,
    n: int,
    poses: PoseRange = PoseRange(),
    expressive: float = 1.0,
    placement: float = PLACEMENT,
) -> Faces:
    """Draw ``n`` faces (seeded by ``rng``: deterministic)."""
    P = {k: _truncnorm(rng, m, s, n) for k, (m, s) in PROPORTIONS.items()}
    x = np.zeros((n, N_MARKERS))
    y = np.zeros((n, N_MARKERS))
    gi = np.clip(P["brow_inner_x"], 0.05, 0.3)
    gm = gi + np.clip(P["brow_middle_f"], 0.25, 0.8) * (0.5 - gi)
    x[:, [0, 1]] = np.stack([-P["forehead_x"], P["forehead_x"]], 1)
    y[:, [0, 1]] = (P["brow_middle_y"] - P["forehead_gap"])[:, None]
    x[:, [2, 3, 4, 5, 6, 7]] = np.stack([-0.5 + 0 * gi, -gm, -gi, gi, gm, 0.5 + 0 * gi], 1)
    y[:, [3, 6]] = P["brow_middle_y"][:, None]
    y[:, [4, 5]] = P["brow_inner_y"][:, None]
    x[:, [8, 9]] = np.stack([-P["cheek_x"], P["cheek_x"]], 1)
    y[:, [8, 9]] = P["cheek_y"][:, None]
    x[:, [10, 11]] = np.stack([-P["mouth_x"], P["mouth_x"]], 1)
    y[:, [10, 11]] = P["mouth_y"][:, None]
    y[:, 12] = P["mouth_y"] - P["lip_top"]
    y[:, 13] = P["mouth_y"] + P["lip_bottom"]
    # Slight asymmetry of the face itself (people are not mirror-symmetric).
    x += rng.normal(0, 0.012, (n, N_MARKERS))
    y += rng.normal(0, 0.012, (n, N_MARKERS))
    # Expression.
    smile = expressive * rng.uniform(0, 1, n) ** 2
    opened = expressive * rng.uniform(0, 1, n) ** 2
    raised = expressive * rng.uniform(-0.5, 1, n) * rng.uniform(0, 1, n)
    x[:, 10] -= SMILE[0] * smile - OPEN[2] * opened
    x[:, 11] += SMILE[0] * smile - OPEN[2] * opened
    y[:, [10, 11]] -= (SMILE[1] * smile)[:, None]
    y[:, 12] -= OPEN[0] * opened
    y[:, 13] += OPEN[1] * opened
    y[:, 2:8] -= (RAISE * raised)[:, None] * np.array([0.6, 0.9, 1.0, 1.0, 0.9, 0.6])
    y[:, [0, 1]] -= (RAISE / 3 * raised)[:, None]
    z = DEPTH[None, :] + rng.normal(0, DEPTH_SD, (n, N_MARKERS))
    z[:, [2, 7]] = rng.normal(0, 0.01, (n, 2))
    # Beads stuck on by hand: off their sites by up to `placement` W, uniform in a disc; a
    # bead is solid, so no two centres closer than MIN_GAP (placements drawn again).
    ox, oy = np.zeros((n, N_MARKERS)), np.zeros((n, N_MARKERS))
    todo = np.ones((n, N_MARKERS), bool)
    rows = np.arange(n)
    eye = np.eye(N_MARKERS, dtype=bool)
    for _ in range(20):
        k = int(todo.sum())
        if not k:
            break
        r = placement * np.sqrt(rng.uniform(0, 1, k))
        a = rng.uniform(0, 2 * np.pi, k)
        ox[todo], oy[todo] = r * np.cos(a), r * np.sin(a)
        rows = rows[todo[rows].any(1)]  # only faces with a bead drawn again
        px, py = x[rows] + ox[rows], y[rows] + oy[rows]
        d = np.hypot(px[:, :, None] - px[:, None, :], py[:, :, None] - py[:, None, :])
        d[:, eye] = np.inf
        todo[:] = False
        todo[rows] = d.min(axis=2) < MIN_GAP
    x += ox
    y += oy
    pose = np.stack(
        [
            rng.uniform(-poses.yaw, poses.yaw, n),
            rng.uniform(-poses.pitch, poses.pitch, n),
            rng.uniform(-poses.roll, poses.roll, n),
        ],
        1,
    )
    return Faces(np.stack([x, y, z], -1), pose, np.stack([smile, opened, raised], 1))


def rotation(yaw, pitch, roll) -> np.ndarray:
    """Rotations (n, 3, 3) head -> camera for angle arrays (n,), degrees.

    Positive yaw turns the nose to the image right, positive pitch tilts it
    down, positive roll turns the face clockwise on screen. z here points
    towards the camera, so a point's depth from the camera is ``distance - z``.
    """
    yw, p, r = (np.radians(np.asarray(v, float)) for v in (yaw, pitch, roll))
    n = yw.shape[0]

    def mat(rows):
        return np.stack([np.stack(r_, -1) for r_ in rows], -2)

    one, zero = np.ones(n), np.zeros(n)
    ry = mat([[np.cos(yw), zero, np.sin(yw)], [zero, one, zero], [-np.sin(yw), zero, np.cos(yw)]])
    rx = mat([[one, zero, zero], [zero, np.cos(p), np.sin(p)], [zero, -np.sin(p), np.cos(p)]])
    rz = mat([[np.cos(r), -np.sin(r), zero], [np.sin(r), np.cos(r), zero], [zero, zero, one]])
    return rz @ rx @ ry


def project(faces: Faces, distance=6.0, head_depth=0.9) -> np.ndarray:
    """Image-plane positions (n, 14, 2) of the beads, in units of W at the face's distance.

    Pinhole projection with the camera ``distance`` W from the brow line (6 W is
    about 60 cm) and the head rotating about a point ``head_depth`` W behind it.
    """
    s = faces.sites.copy()
    s[..., 2] += head_depth
    R = rotation(*faces.pose.T)
    c = np.einsum("nij,nkj->nki", R, s)
    c[..., 2] -= head_depth
    depth = distance - c[..., 2]
    return c[..., :2] * (distance / depth)[..., None]
