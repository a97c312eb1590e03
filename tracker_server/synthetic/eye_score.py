"""Scoring eye measurements against a truth: blink events, the eyes they close, openness and gaze.

The definitions are the real-face development set's (its README), so the
synthetic performer's figures and the real clips' mean the same things:

- an eye is **closed** in a frame when its openness is below :data:`CLOSED`; an
  eye not measured counts as open;
- a **closure event** is a run of frames with at least one eye closed, runs
  apart by up to :data:`MERGE_GAP` open frames merged; its **eyes** are those
  closed for at least half as many of its frames as the more-closed eye, or ever
  below :data:`SHUT`;
- a truth event and a detected one **match** when they overlap once the truth's
  is widened by :data:`TOLERANCE` frames each side, one to one, in time order;
  an unmatched detection on a **partial** dip of the truth (below 0.55, never
  below 0.35: a squint or a half blink) is neither matched nor false;
- **gaze** error is the distance between iris positions (half eye widths), on
  frames where both truth and measurement have one.

Measurements come as rows of the ``track --jsonl`` contract: ``{"frame": i,
"eyes": {"right": {"openness", "iris"} or None, "left": ...} or None}``.
"""

from __future__ import annotations

import numpy as np

CLOSED, SHUT, PARTIAL, MERGE_GAP, TOLERANCE = 0.35, 0.2, 0.55, 2, 2
SIDES = ("right", "left")


def events(openness: dict[str, np.ndarray]) -> list[tuple[int, int, tuple[str, ...]]]:
    """Closure events ``(first, last, eyes)`` (frames inclusive) of per-eye openness series
    (NaN: not measured, counted open)."""
    op = {s: np.nan_to_num(np.asarray(openness[s], float), nan=1.0) for s in SIDES}
    closed = {s: op[s] < CLOSED for s in SIDES}
    runs: list[list[int]] = []
    for i in np.flatnonzero(closed["right"] | closed["left"]):
        if runs and i - runs[-1][1] <= MERGE_GAP + 1:
            runs[-1][1] = int(i)
        else:
            runs.append([int(i), int(i)])
    out = []
    for a, b in runs:
        n = {s: int(closed[s][a : b + 1].sum()) for s in SIDES}
        most = max(n.values())
        eyes = tuple(s for s in SIDES if n[s] and (2 * n[s] >= most or op[s][a : b + 1].min() < SHUT))
        out.append((a, b, eyes))
    return out


def partial_dips(openness: dict[str, np.ndarray]) -> list[tuple[int, int]]:
    """Runs of frames where an eye is below PARTIAL but neither ever below CLOSED."""
    low = np.zeros(len(openness["right"]), bool)
    closed = np.zeros_like(low)
    for s in SIDES:
        o = np.nan_to_num(np.asarray(openness[s], float), nan=1.0)
        low |= o < PARTIAL
        closed |= o < CLOSED
    out = []
    i = 0
    while i < len(low):
        if low[i]:
            j = i
            while j + 1 < len(low) and low[j + 1]:
                j += 1
            if not closed[i : j + 1].any():
                out.append((i, j))
            i = j + 1
        else:
            i += 1
    return out


def _label(eyes) -> str:
    return "both" if len(eyes) == 2 else eyes[0]


def _series(rows, n: int) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
    op = {s: np.full(n, np.nan) for s in SIDES}
    iris = {s: np.full((n, 2), np.nan) for s in SIDES}
    for r in rows:
        i = int(r["frame"])
        e = r.get("eyes")
        if not 0 <= i < n or not isinstance(e, dict):
            continue
        for s in SIDES:
            es = e.get(s)
            if isinstance(es, dict):
                if es.get("openness") is not None:
                    op[s][i] = float(es["openness"])
                if es.get("iris") is not None:
                    iris[s][i] = es["iris"]
    return op, iris


def score(rows, truth: dict) -> dict:
    """Score measurement ``rows`` against ``truth`` (``{"frames": [{"face", "openness": {side: o},
    "iris": {side: [x, y] or None} or None}]}``, frame i at index i).

    Returns a dict: ``frames``, ``face_frames``, ``measured_frac`` (face frames with both
    eyes' openness), ``blink`` {truth_events, detected_events, matched,
    ignored_on_partial, false_events, recall, precision}, ``openness_mae``
    {right, left, both}, ``wink`` {truth_one_eye_events, correct_eye, wrong_eye,
    as_both, missed}, ``false_winks`` (two-eye blinks read as one eye's), ``gaze``
    {err_mean {right, left, both}, zero_err_mean, x_corr}.
    """
    tf = truth["frames"]
    n = len(tf)
    face = np.array([bool(f["face"]) for f in tf])
    t_op = {s: np.array([f["openness"][s] if f["face"] else np.nan for f in tf], float) for s in SIDES}
    t_iris = {
        s: np.array(
            [
                f["iris"][s] if f["face"] and f["iris"] and f["iris"][s] is not None else [np.nan, np.nan]
                for f in tf
            ],
            float,
        )
        for s in SIDES
    }
    p_op, p_iris = _series(rows, n)
    measured = face & np.isfinite(p_op["right"]) & np.isfinite(p_op["left"])
    mae: dict[str, float | None] = {}
    diffs = []
    for s in SIDES:
        m = face & np.isfinite(p_op[s])
        d = np.abs(p_op[s][m] - t_op[s][m])
        diffs.append(d)
        mae[s] = float(d.mean()) if d.size else None
    both = np.concatenate(diffs)
    mae["both"] = float(both.mean()) if both.size else None
    t_ev = events({s: np.where(face, t_op[s], 1.0) for s in SIDES})
    d_ev = events(p_op)
    used: set[int] = set()
    pairs = []
    for k, (a, b, _) in enumerate(t_ev):
        for j, (c, d, _) in enumerate(d_ev):
            if j not in used and c <= b + TOLERANCE and d >= a - TOLERANCE:
                used.add(j)
                pairs.append((k, j))
                break
    dips = partial_dips({s: np.where(face, t_op[s], 1.0) for s in SIDES})
    ignored = {
        j
        for j, (c, d, _) in enumerate(d_ev)
        if j not in used and any(c <= b + TOLERANCE and d >= a - TOLERANCE for a, b in dips)
    }
    counted = len(d_ev) - len(ignored)
    wink = {"truth_one_eye_events": 0, "correct_eye": 0, "wrong_eye": 0, "as_both": 0, "missed": 0}
    false_winks = 0
    matched = dict(pairs)
    for k, ev in enumerate(t_ev):
        tl = _label(ev[2])
        dl = _label(d_ev[matched[k]][2]) if k in matched else "missed"
        if tl != "both":
            wink["truth_one_eye_events"] += 1
            key = (
                "missed"
                if dl == "missed"
                else "as_both"
                if dl == "both"
                else "correct_eye"
                if dl == tl
                else "wrong_eye"
            )
            wink[key] += 1
        elif dl in SIDES:
            false_winks += 1
    errs, zero = {}, []
    for s in SIDES:
        ok = np.isfinite(t_iris[s][:, 0]) & np.isfinite(p_iris[s][:, 0])
        errs[s] = np.linalg.norm(p_iris[s][ok] - t_iris[s][ok], axis=1)
        zero.append(np.linalg.norm(t_iris[s][ok], axis=1))
    errs["both"] = np.concatenate([errs["right"], errs["left"]])
    z = np.concatenate(zero)
    ok2 = np.isfinite(t_iris["right"][:, 0]) & np.isfinite(t_iris["left"][:, 0])
    ok2 &= np.isfinite(p_iris["right"][:, 0]) & np.isfinite(p_iris["left"][:, 0])
    tx = 0.5 * (t_iris["right"][ok2, 0] + t_iris["left"][ok2, 0])
    px = 0.5 * (p_iris["right"][ok2, 0] + p_iris["left"][ok2, 0])
    x_corr = float(np.corrcoef(tx, px)[0, 1]) if ok2.sum() > 2 and tx.std() > 0 and px.std() > 0 else None
    return {
        "frames": n,
        "face_frames": int(face.sum()),
        "measured_frac": float(measured.sum() / max(1, face.sum())),
        "blink": {
            "truth_events": len(t_ev),
            "detected_events": len(d_ev),
            "matched": len(pairs),
            "ignored_on_partial": len(ignored),
            "false_events": counted - len(pairs),
            "recall": len(pairs) / len(t_ev) if t_ev else None,
            "precision": len(pairs) / counted if counted else None,
        },
        "openness_mae": mae,
        "wink": wink,
        "false_winks": false_winks,
        "gaze": {
            "frames": int(errs["both"].size),
            "err_mean": {s: (float(v.mean()) if v.size else None) for s, v in errs.items()},
            "zero_err_mean": float(z.mean()) if z.size else None,
            "x_corr": x_corr,
        },
    }
