"""The tracker on short synthetic-performer sequences, against exact ground truth."""

import numpy as np
import pytest

from protocol.layout import EXPRESSION
from tracker_server.config import TrackerConfig
from tracker_server.pipeline import Pipeline
from tracker_server.synthetic.performer import SyntheticPerformer


def track(scenario, n, size=(320, 240), **kw):
    perf = SyntheticPerformer(scenario, n_frames=n, size=size)
    pl = Pipeline(TrackerConfig(hsv_low=perf.hsv_low, hsv_high=perf.hsv_high, **kw))
    ok, err, swaps, perr = 0, [], 0, []
    for f in perf:
        r = pl.process(f.image, f.t_us)
        if r.status not in ("tracked", "calibrated"):
            continue
        ok += 1
        meas = f.visible & ~r.predicted
        d = np.linalg.norm(r.markers[meas][:, None] - f.markers[None], axis=2)
        err.extend(d[np.arange(len(d)), np.flatnonzero(meas)].tolist())
        swaps += int((d.argmin(axis=1) != np.flatnonzero(meas)).sum())
        e = [m for m in EXPRESSION if meas[m]]
        perr.extend(np.abs(r.params[e] - f.params[e]).ravel().tolist())
    return ok / n, float(np.mean(err)), swaps, float(np.sqrt(np.mean(np.square(perr))))


@pytest.mark.parametrize("scenario,n,max_err", [("calm", 40, 0.3), ("colour", 25, 0.3), ("turns", 40, 0.5)])
def test_tracks_synthetic_sequences_accurately(scenario, n, max_err):
    frac, err, swaps, rms = track(scenario, n)
    assert frac >= 0.99
    assert err <= max_err
    assert swaps == 0
    assert rms < 0.15


def test_red_beads_with_the_default_config_are_learned():
    frac, err, swaps, _ = track("colour", 12, auto_colour=True)
    assert frac >= 0.99 and err <= 0.3 and swaps == 0


@pytest.mark.slow
def test_held_out_hard_sequence_has_no_label_swaps():
    """320x240, blur, strong noise, JPEG, a bead-coloured ball and a hand over the face, beads
    on the upper edge of dark brows, and a seed the tracker was never tuned on: through the
    hand and after it, no marker takes another's bead (a bead it is unsure of is lost)."""
    perf = SyntheticPerformer("hard_brows", seed=101, n_frames=175)
    pl = Pipeline(TrackerConfig(hsv_low=perf.hsv_low, hsv_high=perf.hsv_high, auto_colour=True))
    trackable = tracked = swaps = 0
    for f in perf:
        r = pl.process(f.image, f.t_us)
        ok = r.status in ("tracked", "calibrated")
        if f.visible[[0, 1, 8, 9]].all() and not f.occluded:
            trackable += 1
            tracked += ok
        if not ok:
            continue
        meas = f.visible & ~r.predicted
        d = np.linalg.norm(r.markers[meas][:, None] - f.markers[None], axis=2)
        d[:, ~f.visible] = np.inf
        swaps += int((d.argmin(axis=1) != np.flatnonzero(meas)).sum())
    assert swaps == 0
    assert tracked >= 0.95 * trackable
