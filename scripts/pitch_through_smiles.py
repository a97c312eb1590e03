#!/usr/bin/env python3
"""How far a smile reads as a nod: the tracker's pitch against a rigid reference through the smiles.

    scripts/pitch_through_smiles.py OUT.jsonl NAME.rigidpose.json NAME.truth.json

A real performer who smiles also moves the head, so "the pitch does not move through a
smile" is measured against a rigid head pose reference (the development set's
``NAME.rigidpose.json``: per frame [yaw, pitch, roll] degrees from the face's rigid points,
relative to its first face frame, null where there is no face). Both series are taken
relative to their first common frame; the reference's pitch gets the sign and the scale in
[0.7, 1.5] that fit the tracker's best (its depth is approximate), as the development
set's ``score_pose.py`` does. The smile frames are the face frames (every bead visible, no
hand) whose mouth corners (m10, m11 of ``NAME.truth.json``, the true bead centres) are
displaced from neutral by more than half their largest displacement in the clip, after the
head's motion is taken out by the similarity that maps the neutral reference beads onto the
frame's. Through them the tracker's pitch minus the scaled reference's is what the smile
added: its mean (a smile read as a steady tilt), its RMS and its span (max - min). Prints
JSON with those and the two pitches' own spans there, in degrees.
"""

from __future__ import annotations

import argparse
import json
import sys

import numpy as np

from facecast_devtools.pose_reference import add_pose_arguments, pose_pairs

_REF = [0, 1, 8, 9]
_MOUTH = [10, 11]


def smile_share(markers: np.ndarray, neutral: np.ndarray) -> float:
    """The mouth corners' mean displacement from ``neutral`` in face widths, both (14, 2) px,
    the head's motion taken out by the similarity of the reference beads."""

    def centred(p):
        c = p[_REF].mean(axis=0)
        return (p[:, 0] - c[0]) + 1j * (p[:, 1] - c[1])

    zn, zm = centred(neutral), centred(markers)
    s = np.vdot(zn[_REF], zm[_REF]) / np.vdot(zn[_REF], zn[_REF])
    fw = abs(neutral[2, 0] - neutral[7, 0])
    return float(np.abs(zm[_MOUTH] / s - zn[_MOUTH]).mean() / fw)


def measure(ours, ref, smile) -> dict:
    """``ours``, ``ref`` (n,) pitch degrees of the same frames, ``smile`` (n,) each frame's
    :func:`smile_share`: the figures this script prints."""
    e = np.asarray(ours, float)
    r = np.asarray(ref, float)
    e, r = e - e[0], r - r[0]
    sign = 1.0 if np.dot(e, r) >= 0 else -1.0
    e = sign * e
    scale = float(np.clip(np.dot(e, r) / max(float(np.dot(r, r)), 1e-9), 0.7, 1.5))
    sm = np.asarray(smile, float)
    on = sm > 0.5 * sm.max() if sm.max() > 0 else np.zeros(len(sm), bool)
    if not on.any():
        return {"smile_frames": 0}
    d = e[on] - scale * r[on]
    return {
        "smile_frames": int(on.sum()),
        "scale": round(scale, 2),
        "mean_deg": round(float(d.mean()), 2),
        "rms_deg": round(float(np.sqrt((d**2).mean())), 2),
        "span_deg": round(float(np.ptp(d)), 2),
        "pitch_span_deg": round(float(np.ptp(e[on])), 2),
        "ref_span_deg": round(float(np.ptp(scale * r[on])), 2),
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_pose_arguments(ap)
    ap.add_argument("truth", help="NAME.truth.json, the true bead centres")
    a = ap.parse_args(argv)
    try:
        truth = json.load(open(a.truth))
        neutral = np.array(truth["neutral_px"], float)
        frames = {f["frame"]: f for f in truth["frames"]}
        ours, theirs, smile = [], [], []
        for i, hp, ref in pose_pairs(a.jsonl, a.rigidpose):
            f = frames.get(i)
            if f is None or f.get("occluded_by_hand") or not all(f["visible"]):
                continue
            ours.append(hp["pitch"])
            theirs.append(ref[1])
            smile.append(smile_share(np.array(f["markers"], float), neutral))
    except (OSError, ValueError, KeyError, TypeError, IndexError) as e:
        print(f"pitch_through_smiles: cannot read the inputs ({e}); give a track --jsonl output, "
              "a rigidpose.json and a truth.json of the same clip", file=sys.stderr)  # fmt: skip
        return 2
    if not ours:
        print("pitch_through_smiles: no frame has both a head pose and a reference", file=sys.stderr)
        return 2
    print(json.dumps(measure(ours, theirs, smile)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
