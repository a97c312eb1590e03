// Jitter buffer and timeline in the browser, after animation_client/playback/
// (jitter.py, timeline.py): frames are placed on the local clock by their transit
// (arrival - capture); the least delayed frame of the last 2 s is the base and the
// playout delay is the 70th percentile of the excess over it (at most 250 ms). A
// display tick shows the stream as it was at `now - (base + delay)`, interpolating
// between frames; past the newest frame it holds. When frames stop: hold the last
// expression (holding), then ease to neutral (easing, neutral); when they resume,
// blend back in. Times are seconds on the page's clock, passed in.
//
// A frame is 17 rows of (h, v): the 14 markers (NaN for reference rows) and the head
// pose as (roll, scale - 1), (x, y) in face widths, (yaw, pitch), so the pose is
// interpolated, held and eased exactly like the expression.

import { EXPRESSION, N_MARKERS } from "./packets.js";

export const CONFIG = {
  stallS: 0.25,
  holdS: 1.5,
  easeS: 1.0,
  resumeS: 0.15,
  resyncS: 2.0,
  slew: 0.1,
  windowS: 2.0,
  quantile: 0.7,
  marginS: 0.001,
  maxDelayS: 0.25,
  maxFrames: 64,
};

const ROWS = N_MARKERS + 3;

export function ease(x) {
  x = Math.min(Math.max(x, 0), 1);
  return 0.5 - 0.5 * Math.cos(Math.PI * x);
}

export function neutralState() {
  const s = new Float64Array(ROWS * 2);
  for (const m of [0, 1, 8, 9]) s[2 * m] = s[2 * m + 1] = NaN;
  return s;
}

class PlayoutDelay {
  constructor(cfg) {
    this.cfg = cfg;
    this.recent = []; // [arrival, transit], arrival order
    this.sorted = [];
  }
  update(transit, now) {
    this.recent.push([now, transit]);
    let i = this.sorted.findIndex((x) => x > transit);
    if (i < 0) i = this.sorted.length;
    this.sorted.splice(i, 0, transit);
    const horizon = now - this.cfg.windowS;
    while (this.recent.length > 1 && this.recent[0][0] < horizon) {
      const [, old] = this.recent.shift();
      this.sorted.splice(this.sorted.indexOf(old), 1);
    }
  }
  reset() {
    this.recent = [];
    this.sorted = [];
  }
  get base() {
    return this.sorted.length ? this.sorted[0] : null;
  }
  get delay() {
    const s = this.sorted;
    if (!s.length) return this.cfg.marginS;
    const k = Math.min(s.length - 1, Math.floor(this.cfg.quantile * (s.length - 1) + 0.5));
    return Math.min(this.cfg.maxDelayS, s[k] - s[0] + this.cfg.marginS);
  }
}

export class Playback {
  constructor(cfg = CONFIG) {
    this.cfg = cfg;
    this.delay = new PlayoutDelay(cfg);
    this.frames = []; // {t, index, p}
    this.offset = null;
    this.lastSample = null;
    this.lastArrival = null;
    this.known = neutralState();
    this.shown = neutralState();
    this.resume = null;
    this.stalled = false;
    this.pushed = 0;
  }

  /**
   * A frame that arrived at `now`: `params` 14 [h, v] or null (missing markers keep
   * their last value), `pose` 3 [a, b] rows or null (the last pose stays).
   */
  push(index, tUs, params, now, pose = null) {
    const cfg = this.cfg;
    const t = tUs / 1e6;
    const p = Float64Array.from(this.known);
    for (const m of EXPRESSION) {
      const v = params[m];
      if (v) {
        p[2 * m] = v[0];
        p[2 * m + 1] = v[1];
      }
    }
    if (pose) for (let r = 0; r < 3; r++) (p[2 * (N_MARKERS + r)] = pose[r][0]), (p[2 * (N_MARKERS + r) + 1] = pose[r][1]);
    this.known = p;
    if (this.frames.length) {
      const last = this.frames[this.frames.length - 1].t;
      if (t <= last - 1e-9 && t > last - cfg.resyncS) return;
      if (t <= last - cfg.resyncS || t > last + cfg.resyncS) this._restart();
    }
    if (this.stalled) {
      this.resume = [now, Float64Array.from(this.shown)];
      this.stalled = false;
      this.frames = [];
      this.offset = null;
    }
    this.delay.update(now - t, now);
    if (this.offset === null) this.offset = this.delay.base + this.delay.delay;
    this.frames.push({ t, index, p });
    if (this.frames.length > cfg.maxFrames) this.frames.shift();
    this.lastArrival = now;
    this.pushed += 1;
  }

  _restart() {
    this.frames = [];
    this.offset = null;
    this.delay.reset();
  }

  /** Local time from which a frame captured at `tUs` is shown (null before any frame). */
  due(tUs) {
    return this.offset === null ? null : tUs / 1e6 + this.offset;
  }

  /** What to show at `now`: {params (17 x 2 flat), state, index, captureUs, neutralWeight}. */
  sample(now) {
    const cfg = this.cfg;
    if (!this.frames.length || this.offset === null) {
      this.shown = neutralState();
      return { params: this.shown, state: "waiting", index: null, captureUs: null, neutralWeight: 0 };
    }
    if (this.lastSample !== null && now > this.lastSample) {
      const step = cfg.slew * (now - this.lastSample);
      const want = this.delay.base + this.delay.delay;
      this.offset += Math.min(Math.max(want - this.offset, -step), step);
    }
    this.lastSample = now;
    const target = now - this.offset;
    const fr = this.frames;
    let k = 0;
    while (k < fr.length && fr[k].t <= target) k++;
    let raw;
    let index;
    let shownT;
    if (k === 0) {
      ({ p: raw, index, t: shownT } = fr[0]);
    } else if (k < fr.length) {
      const a = fr[k - 1];
      const b = fr[k];
      const w = (target - a.t) / (b.t - a.t);
      raw = a.p.map((x, i) => x + w * (b.p[i] - x));
      index = a.index;
      shownT = target;
    } else {
      ({ p: raw, index, t: shownT } = fr[fr.length - 1]);
    }
    const drop = Math.min(k - 1, fr.length - 2);
    if (drop > 0) fr.splice(0, drop);
    let params = Float64Array.from(raw);
    let state = "playing";
    let nw = 0;
    const quiet = now - this.lastArrival;
    if (quiet > cfg.stallS) {
      this.stalled = true;
      const over = quiet - cfg.stallS - cfg.holdS;
      if (over <= 0) state = "holding";
      else {
        nw = ease(over / cfg.easeS);
        state = nw < 1 ? "easing" : "neutral";
        params = params.map((x) => x * (1 - nw));
      }
    }
    if (this.resume !== null) {
      const [t0, start] = this.resume;
      const r = (now - t0) / cfg.resumeS;
      if (r >= 1) this.resume = null;
      else params = params.map((x, i) => start[i] + ease(r) * (x - start[i]));
    }
    this.shown = params;
    return { params, state, index, captureUs: shownT * 1e6, neutralWeight: nw };
  }
}

/** The 14 [h, v] rows of a sample's flat params (reference rows NaN). */
export function markerRows(flat) {
  const out = [];
  for (let m = 0; m < N_MARKERS; m++) out.push([flat[2 * m], flat[2 * m + 1]]);
  return out;
}

/** The pose rows of a sample's flat params: [[roll, scale - 1], [x, y], [yaw, pitch]]. */
export function poseRows(flat) {
  const o = 2 * N_MARKERS;
  return [
    [flat[o], flat[o + 1]],
    [flat[o + 2], flat[o + 3]],
    [flat[o + 4], flat[o + 5]],
  ];
}
