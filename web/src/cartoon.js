// The cartoon face in the browser: animation_client/faces/cartoon.py's layers, derived
// the same way from the same parameters, point for point, with the same colours and
// gradients (animation_client/faces/shapes.py). The face has its own conformation; its
// neutral marker positions give, through the face metrics of design.md, its own maxima,
// and parameters are applied as neutral + params * maxima, so one stream drives this
// face as it drives the Python client's. tests/test_web_face.py runs both on the same
// frames and compares every vertex, so the two cannot drift apart unnoticed.
//
// Coordinates are canvas pixels (x right, y down). A part is {name, colour, alpha, inner,
// edges, tris}: colour [r, g, b] and alpha on its outline, inner [r, g, b, a] at a fan's
// centre or on a strip's second polyline (null: flat), edges "fan", "strip" or "none"
// (how the triangles were made), tris a flat array [x0, y0, x1, y1, x2, y2, ...].

import { HeadGeometry, isNeutral } from "./head.js";

// RGBA, as cartoon.py's.
export const COLOURS = {
  skin: [240, 196, 150, 255],
  skin_lit: [250, 212, 170, 255],
  skin_shade: [226, 178, 132, 255],
  hair: [90, 52, 30, 255],
  hair_shade: [66, 38, 22, 255],
  hair_shine: [124, 78, 46, 255],
  ear: [232, 184, 140, 255],
  neck: [206, 158, 118, 255],
  neck_lit: [218, 168, 126, 255],
  shadow: [120, 60, 40, 70],
  shirt: [60, 96, 140, 255],
  shirt_shade: [44, 72, 108, 255],
  collar: [238, 238, 232, 255],
  tongue: [200, 84, 96, 255],
  tongue_lit: [226, 118, 126, 255],
  cheek: [244, 150, 140, 0],
  cheek_glow: [244, 150, 140, 150],
  nose: [222, 170, 126, 255],
  mouth_interior: [96, 18, 36, 255],
  mouth_deep: [52, 8, 20, 255],
  teeth: [252, 250, 236, 255],
  teeth_shade: [214, 206, 196, 255],
  tooth_dark: [160, 140, 126, 255],
  lip: [204, 72, 84, 255],
  lip_lit: [226, 104, 112, 255],
  lip_top: [180, 60, 74, 255],
  lip_line: [140, 40, 52, 255],
  lip_shine: [255, 236, 236, 90],
  eye_white: [250, 250, 250, 255],
  eye_shade: [212, 214, 222, 255],
  iris: [70, 112, 160, 255],
  iris_deep: [42, 74, 118, 255],
  pupil: [40, 70, 120, 255],
  pupil_dark: [22, 22, 30, 255],
  glint: [255, 255, 255, 230],
  lash: [48, 28, 20, 255],
  brow: [64, 36, 20, 255],
  chin: [200, 140, 110, 80],
  background: [200, 224, 236, 255],
  background_top: [176, 206, 226, 255],
};
const C = COLOURS;
const alpha = (c, a) => [c[0], c[1], c[2], a];

export const CONFORMATION = {
  size: 512,
  head_width: 300,
  head_height: 380,
  eye_spacing: 120,
  eye_width: 52,
  eye_height: 30,
  eye_y: 230,
  brow_gap: 36,
  brow_length: 70,
  brow_thickness: 12,
  mouth_width: 110,
  mouth_y: 370,
  lip_thickness: 14,
  jaw_width: 240,
  gain: 1,
};

export const PRESETS = {
  standard: CONFORMATION,
  narrow: { ...CONFORMATION, head_width: 220, head_height: 420, eye_spacing: 92, eye_width: 40, eye_height: 28, brow_length: 52, mouth_width: 76, jaw_width: 170, mouth_y: 385, eye_y: 225 },
  wide: { ...CONFORMATION, head_width: 400, head_height: 330, eye_spacing: 170, eye_width: 64, eye_height: 30, brow_length: 96, mouth_width: 170, jaw_width: 360, mouth_y: 360, eye_y: 240, brow_thickness: 14 },
};

// ------------------------------------------------------------------ geometry helpers

export function linspace(a, b, n) {
  if (n === 1) return [a];
  const step = (b - a) / (n - 1);
  const out = [];
  for (let i = 0; i < n; i++) out.push(i === n - 1 ? b : a + i * step);
  return out;
}

export function ellipse(cx, cy, rx, ry, n = 32) {
  const out = [];
  for (let i = 0; i < n; i++) {
    const t = ((2 * Math.PI) / n) * i;
    out.push([cx + rx * Math.cos(t), cy + ry * Math.sin(t)]);
  }
  return out;
}

/** Triangles of a star-shaped polygon as a fan from its centroid. */
export function fan(poly) {
  let cx = 0;
  let cy = 0;
  for (const [x, y] of poly) (cx += x), (cy += y);
  cx /= poly.length;
  cy /= poly.length;
  const out = [];
  for (let i = 0; i < poly.length; i++) {
    const a = poly[i];
    const b = poly[(i + 1) % poly.length];
    out.push(cx, cy, a[0], a[1], b[0], b[1]);
  }
  return out;
}

/** Triangles of the band between polylines a and b of the same length. */
export function strip(a, b) {
  const out = [];
  for (let i = 0; i + 1 < a.length; i++) out.push(a[i][0], a[i][1], a[i + 1][0], a[i + 1][1], b[i + 1][0], b[i + 1][1]);
  for (let i = 0; i + 1 < a.length; i++) out.push(a[i][0], a[i][1], b[i + 1][0], b[i + 1][1], b[i][0], b[i][1]);
  return out;
}

/** Quadratic curve from p0 to p2 through `mid` halfway, n points. */
export function through(p0, mid, p2, n = 16) {
  const ctrl = [2 * mid[0] - (p0[0] + p2[0]) / 2, 2 * mid[1] - (p0[1] + p2[1]) / 2];
  return linspace(0, 1, n).map((t) => [
    (1 - t) ** 2 * p0[0] + 2 * (1 - t) * t * ctrl[0] + t * t * p2[0],
    (1 - t) ** 2 * p0[1] + 2 * (1 - t) * t * ctrl[1] + t * t * p2[1],
  ]);
}

/** A Catmull-Rom curve through control points, n points, ends included. */
export function smoothCurve(points, n = 24) {
  const P = [[2 * points[0][0] - points[1][0], 2 * points[0][1] - points[1][1]], ...points];
  const m = points.length;
  P.push([2 * points[m - 1][0] - points[m - 2][0], 2 * points[m - 1][1] - points[m - 2][1]]);
  const seg = P.length - 3;
  return linspace(0, seg, n).map((t) => {
    const k = Math.min(Math.trunc(t), seg - 1);
    const u = t - k;
    const [p0, p1, p2, p3] = [P[k], P[k + 1], P[k + 2], P[k + 3]];
    return [0, 1].map((d) =>
      0.5 * (2 * p1[d] + (-p0[d] + p2[d]) * u + (2 * p0[d] - 5 * p1[d] + 4 * p2[d] - p3[d]) * u * u + (-p0[d] + 3 * p1[d] - 3 * p2[d] + p3[d]) * u ** 3),
    );
  });
}

const add = (p, d) => [p[0] + d[0], p[1] + d[1]];

// ------------------------------------------------------------------ conformation

/** The cartoon's neutral marker positions, 14 [x, y]. */
export function neutralOf(c) {
  const m = c.size / 2;
  const ey = c.eye_y;
  const by = c.eye_y - c.brow_gap;
  const el = m - c.eye_spacing / 2;
  const er = m + c.eye_spacing / 2;
  const bl = c.brow_length / 2;
  const t = c.lip_thickness / 2;
  return [
    [m - c.eye_spacing * 0.4, by - 70],
    [m + c.eye_spacing * 0.4, by - 70],
    [el - bl, by + 4],
    [el, by - 6],
    [el + bl, by + 2],
    [er - bl, by + 2],
    [er, by - 6],
    [er + bl, by + 4],
    [el - 8, ey + 60],
    [er + 8, ey + 60],
    [m - c.mouth_width / 2, c.mouth_y],
    [m + c.mouth_width / 2, c.mouth_y],
    [m, c.mouth_y - t],
    [m, c.mouth_y + t],
  ];
}

/** Face metrics of design.md (protocol.layout.FaceMetrics.from_neutral). */
export function metricsOf(p) {
  return {
    face_width: Math.abs(p[2][0] - p[7][0]),
    face_height: (Math.abs(p[2][1] - p[10][1]) + Math.abs(p[7][1] - p[11][1])) / 2,
    forehead_height: (Math.abs(p[0][1] - p[3][1]) + Math.abs(p[1][1] - p[6][1])) / 2,
    mouth_width: Math.abs(p[10][0] - p[11][0]),
    brow_separation: Math.abs(p[4][0] - p[5][0]),
  };
}

/** Normalisation maxima (FaceMetrics.maxima): 14 [h, v], NaN for reference markers. */
export function maximaOf(m) {
  const out = Array.from({ length: 14 }, () => [NaN, NaN]);
  const corner = [(m.face_width - m.mouth_width) / 2, m.face_height / 3];
  const lip = [m.mouth_width / 2, m.face_height / 3];
  const brow = [m.brow_separation / 2, m.forehead_height / 3];
  out[10] = out[11] = corner;
  out[12] = out[13] = lip;
  for (const i of [2, 3, 4, 5, 6, 7]) out[i] = brow;
  return out;
}

/** A polygon's points shifted by d. */
const shifted = (poly, d) => poly.map((q) => [q[0] + d[0], q[1] + d[1]]);
const clip = (v, lo, hi) => Math.min(Math.max(v, lo), hi);

/** Python's round(): halves to even (shapes.mix rounds so). */
function roundEven(x) {
  const r = Math.round(x);
  return Math.abs(x % 1) === 0.5 && r % 2 !== 0 ? r - 1 : r;
}

/** The colour `t` of the way from c0 to c1 (RGBA, shapes.mix). */
export function mix(c0, c1, t) {
  t = clip(t, 0, 1);
  return c0.map((x, i) => roundEven(x + (c1[i] - x) * t));
}

/** np.interp: x in increasing xp, clamped at the ends. */
function interp(x, xp, fp) {
  const n = xp.length;
  if (x <= xp[0]) return fp[0];
  if (x >= xp[n - 1]) return fp[n - 1];
  let j = 1;
  while (j < n - 1 && xp[j] < x) j++;
  while (j > 1 && xp[j - 1] >= x) j--;
  const w = (x - xp[j - 1]) / (xp[j] - xp[j - 1]);
  return fp[j - 1] + w * (fp[j] - fp[j - 1]);
}

/** The band between polylines a and b cut across into `count` pieces [a_i, b_i, u] (shapes.segments). */
export function segments(a, b, count, gap = 0.08, points = 4) {
  const t = linspace(0, 1, a.length);
  const cols = [a.map((q) => q[0]), a.map((q) => q[1]), b.map((q) => q[0]), b.map((q) => q[1])];
  const span = linspace(0, 1 - gap, points);
  const out = [];
  for (let k = 0; k < count; k++) {
    const pa = [];
    const pb = [];
    for (const s of span) {
      const ts = (k + 0.5 * gap + s) / count;
      const v = cols.map((c) => interp(ts, t, c));
      pa.push([v[0], v[1]]);
      pb.push([v[2], v[3]]);
    }
    out.push([pa, pb, (k + 0.5) / count]);
  }
  return out;
}

/** A part: its outline colour (RGBA), its gradient's other end (null: flat), how it was made. */
function part(name, colour, tris, edges = "none", inner = null, aa = true) {
  return { name, colour: colour.slice(0, 3), alpha: colour[3], inner, edges, aa, tris };
}
const ofFan = (name, colour, poly, inner = null) => part(name, colour, fan(poly), "fan", inner);
const ofStrip = (name, colour, a, b, inner = null) => part(name, colour, strip(a, b), "strip", inner);

// ------------------------------------------------------------------ behaviour

const OPEN_AT = 0.72;
const SHUT_AT = 0.2;
const WIDEST = -0.25;
const GAZE_LIMIT = 35;

/** The lid's closure for a measured openness in [0, 1] (faces/eyes.py closure_of). */
export function closureOf(openness) {
  const o = clip(openness, 0, 1);
  if (o >= OPEN_AT) return (WIDEST * (o - OPEN_AT)) / (1 - OPEN_AT);
  return Math.min(1, (OPEN_AT - o) / (OPEN_AT - SHUT_AT));
}

const ease = (x) => 0.5 - 0.5 * Math.cos(Math.PI * clip(x, 0, 1));

/** Random blinks: intervals of min + Exponential(mean - min) seconds; `random` is injected. */
export class Blinker {
  constructor(random = Math.random, meanInterval = 3.5, minInterval = 0.8, closeS = 0.07, shutS = 0.05, openS = 0.14) {
    Object.assign(this, { random, meanInterval, minInterval, closeS, shutS, openS });
    this.next = null;
    this.blinks = 0;
  }
  after(t) {
    return t + this.minInterval - Math.log(1 - this.random()) * (this.meanInterval - this.minInterval);
  }
  closure(now) {
    let start = this.next === null ? this.after(now) : this.next;
    const total = this.closeS + this.shutS + this.openS;
    while (now - start >= total) {
      this.blinks += 1;
      start = this.after(start + total);
    }
    this.next = start;
    const dt = now - start;
    if (dt < 0) return 0;
    if (dt < this.closeS) return ease(dt / this.closeS);
    if (dt < this.closeS + this.shutS) return 1;
    return 1 - ease((dt - this.closeS - this.shutS) / this.openS);
  }
}

/**
 * The two eyes of one face (faces/eyes.py EyeDriver), from a frame's eyes block
 * ({right, left}: {openness, gaze: [yaw, pitch] | null} or null) or, with none measured,
 * blinking. update() gives [panel left, panel right] looks {closure, gaze}.
 */
export class EyeDriver {
  constructor(random = Math.random) {
    this.blinker = new Blinker(random);
    this.gaze = [
      [0, 0],
      [0, 0],
    ];
    this.measured = false;
  }
  update(eyes, now) {
    const sides = eyes ? [eyes.right, eyes.left] : [null, null];
    const closures = sides.map((e) => (e ? closureOf(e.openness) : NaN));
    if (closures.every(Number.isNaN)) {
      this.measured = false;
      const c = this.blinker.closure(now);
      return [0, 1].map((k) => ({ closure: c, gaze: this.gaze[k] }));
    }
    this.measured = true;
    if (Number.isNaN(closures[0])) closures[0] = closures[1];
    if (Number.isNaN(closures[1])) closures[1] = closures[0];
    const gazes = sides.map((e) => (e && e.gaze ? e.gaze : null));
    return [0, 1].map((k) => {
      const g = gazes[k] ?? gazes[1 - k] ?? this.gaze[k];
      const gaze = [clip(g[0], -GAZE_LIMIT, GAZE_LIMIT), clip(g[1], -GAZE_LIMIT, GAZE_LIMIT)];
      this.gaze[k] = gaze;
      return { closure: clip(closures[k], WIDEST, 1), gaze };
    });
  }
}

/** Open past `openAt` lip separation, shut again only below `closeAt`. */
export class MouthLatch {
  constructor(openAt = 0.15, closeAt = 0.08) {
    Object.assign(this, { openAt, closeAt, open: false });
  }
  update(sep) {
    if (this.open && sep < this.closeAt) this.open = false;
    else if (!this.open && sep > this.openAt) this.open = true;
    return this.open;
  }
}

// Depth above the head's relief per part, in relief heights; the body does not turn.
const DEPTH = { nose: 0.3, nostril: 0.3, nose_shade: 0.3, hair_back: -0.1, ear: -0.05 };
const LID_POINTS = 12;
const BODY_FOLLOWS = 0.8; // of the head's shift and scale the shoulders follow
const BODY_ROLL = 0.2; // of the head's roll the shoulders follow
const NECK_TURNS = 0.35; // of the head's turn and tilt the neck's top follows

// ------------------------------------------------------------------ the face

export class CartoonFace {
  constructor(conformation = CONFORMATION, { random = Math.random } = {}) {
    const c = (this.c = conformation);
    this.neutral = neutralOf(c);
    this.metrics = metricsOf(this.neutral);
    this.maxima = maximaOf(this.metrics).map(([h, v]) => [h * c.gain, v * c.gain]);
    this.eyes = new EyeDriver(random);
    this.blinker = this.eyes.blinker;
    this.mouth = new MouthLatch();
    this.lipSeparation = 0;
    this.chinY = c.eye_y + c.head_height * 0.62;
    const top = this.chinY - c.head_height * 1.1;
    const k = (this.k = Math.min(1, (0.7 * c.size) / (1.1 * c.head_height), (0.8 * c.size) / (1.15 * c.head_width)));
    this.offset = [(c.size / 2) * (1 - k), 0.04 * c.size - top * k];
    const headCy = this.chinY - c.head_height / 2;
    const pivot = [c.size / 2, this.chinY - 0.12 * c.head_height];
    const g = new HeadGeometry([c.size / 2, headCy], [c.head_width / 2, c.head_height / 2], pivot, this.metrics.face_width).scaled(k, k);
    [this.back, this.front] = this.staticParts();
    this.head = new HeadGeometry(add(g.centre, this.offset), g.radii, add(g.pivot, this.offset), g.faceWidth, g.depth);
    this.bodyRest = this.bodyParts();
    const u = linspace(0, 1, LID_POINTS);
    this.lashThick = { 1: u.map((x) => 0.8 + 2.4 * x ** 1.5), [-1]: u.map((x) => 0.8 + 2.4 * (1 - x) ** 1.5) };
    const a0 = Math.acos(0.85);
    this.lowLid = linspace(a0, Math.PI - a0, 8)
      .reverse()
      .map((a) => [Math.cos(a), Math.sin(a)]);
  }

  /** Marker positions on this cartoon for parameters (14 [h, v]; NaN or null: neutral). */
  positions(params) {
    return this.neutral.map((n, i) => {
      const p = params[i];
      const mx = this.maxima[i];
      const h = p && !Number.isNaN(p[0]) ? p[0] : 0;
      const v = p && !Number.isNaN(p[1]) ? p[1] : 0;
      return [n[0] + h * (Number.isNaN(mx[0]) ? 0 : mx[0]), n[1] + v * (Number.isNaN(mx[1]) ? 0 : mx[1])];
    });
  }

  place(flat) {
    const out = new Float64Array(flat.length);
    for (let i = 0; i < flat.length; i += 2) {
      out[i] = flat[i] * this.k + this.offset[0];
      out[i + 1] = flat[i + 1] * this.k + this.offset[1];
    }
    return out;
  }

  /**
   * Everything to draw, back to front: the body, then the head's parts placed and moved
   * by `pose` ({roll, scale, x, y, yaw, pitch}). `eyes`: the frame's eyes block or null.
   */
  frame(params, now, pose, eyes = null) {
    const head = this.parts(params, now, eyes);
    const moved = head.map((p) => {
      const pts = this.place(p.tris);
      this.head.apply(pts, pose, DEPTH[p.name] ?? 0);
      return { ...p, tris: pts };
    });
    return [...this.body(pose), ...moved];
  }

  // -- the body

  bodyFrame() {
    const c = this.c;
    const size = c.size;
    const cx = size / 2;
    const k = this.k;
    const chin = [cx * k + this.offset[0], this.chinY * k + this.offset[1]];
    const neckW = 0.36 * (c.jaw_width / 2) * k;
    const shoulderY = chin[1] + 0.55 * (size - chin[1]);
    const mouthY = c.mouth_y * k + this.offset[1];
    const neckTop = chin[1] - 0.45 * (chin[1] - mouthY);
    return { cx, size, chin, neckW, shoulderY, neckTop };
  }

  bodyParts() {
    const { cx, size, neckW, shoulderY } = this.bodyFrame();
    const sh = smoothCurve(
      [
        [cx - size * 0.62, size + 4],
        [cx - size * 0.4, shoulderY + 26],
        [cx - neckW * 1.9, shoulderY],
        [cx, shoulderY - 6],
        [cx + neckW * 1.9, shoulderY],
        [cx + size * 0.4, shoulderY + 26],
        [cx + size * 0.62, size + 4],
      ],
      20,
    );
    const parts = [ofStrip("shoulders", C.shirt, sh, sh.map(([x]) => [x, size + 40]), C.shirt_shade)];
    const bx = neckW * 1.12;
    const collar = [
      [cx - bx - neckW * 0.25, shoulderY + 2],
      [cx - bx * 0.5, shoulderY + neckW * 0.35],
      [cx, shoulderY + neckW * 0.9],
      [cx + bx * 0.5, shoulderY + neckW * 0.35],
      [cx + bx + neckW * 0.25, shoulderY + 2],
      [cx, shoulderY + neckW * 0.55],
    ];
    parts.push(ofFan("collar", C.collar, collar));
    return parts;
  }

  /** Flat points of the body moved as the shoulders follow the head (CartoonFace.body_map). */
  bodyMap(pts, pose) {
    const size = this.c.size;
    const k = BODY_FOLLOWS;
    const a = ((pose.roll * BODY_ROLL) * Math.PI) / 180;
    const sc = 1 + (pose.scale - 1) * k;
    const ca = Math.cos(a) * sc;
    const sa = Math.sin(a) * sc;
    const fw = this.head.faceWidth;
    const out = new Float64Array(pts.length);
    for (let i = 0; i < pts.length; i += 2) {
      const dx = pts[i] - size / 2;
      const dy = pts[i + 1] - size;
      out[i] = size / 2 + ca * dx - sa * dy + k * pose.x * fw;
      out[i + 1] = size + sa * dx + ca * dy + k * pose.y * fw;
    }
    return out;
  }

  /** The shoulders and collar, and the neck joining them to the head (panel coordinates). */
  body(pose) {
    const { cx, chin, neckW, shoulderY, neckTop } = this.bodyFrame();
    const moving = !isNeutral(pose);
    let top = [cx - neckW, neckTop, cx + neckW, neckTop];
    let base = [cx - neckW * 1.12, shoulderY + 6, cx + neckW * 1.12, shoulderY + 6];
    if (moving) {
      top = this.head.apply(Float64Array.from(top), { ...pose, yaw: pose.yaw * NECK_TURNS, pitch: pose.pitch * NECK_TURNS });
      base = this.bodyMap(base, pose);
    }
    const ts = linspace(0, 1, 10);
    const sides = [0, 1].map((k) => {
      const p0 = [top[2 * k], top[2 * k + 1]];
      const p3 = [base[2 * k], base[2 * k + 1]];
      const h = (p3[1] - p0[1]) / 2.5;
      const p1 = [p0[0], p0[1] + h];
      const p2 = [p3[0], p3[1] - h];
      return ts.map((t) =>
        [0, 1].map((d) => (1 - t) ** 3 * p0[d] + 3 * (1 - t) ** 2 * t * p1[d] + 3 * (1 - t) * t * t * p2[d] + t ** 3 * p3[d]),
      );
    });
    const [left, right] = sides;
    const mid = left.map((l, i) => [(l[0] + right[i][0]) / 2, (l[1] + right[i][1]) / 2]);
    const parts = [
      ofStrip("neck", C.neck, left, shifted(mid, [0.5, 0]), C.neck_lit),
      ofStrip("neck", C.neck, right, shifted(mid, [-0.5, 0]), C.neck_lit),
    ];
    let shade = fan(ellipse(cx, neckTop + 0.55 * (chin[1] - neckTop) + 10, neckW * 1.25, 0.5 * (chin[1] - neckTop) + 10, 24));
    if (moving) {
      // fan of the moved outline: the centroid of moved points, as the Python face does
      const outline = Float64Array.from(ellipse(cx, neckTop + 0.55 * (chin[1] - neckTop) + 10, neckW * 1.25, 0.5 * (chin[1] - neckTop) + 10, 24).flat());
      this.head.apply(outline, pose);
      const poly = [];
      for (let i = 0; i < outline.length; i += 2) poly.push([outline[i], outline[i + 1]]);
      shade = fan(poly);
    }
    parts.push(part("jaw_shadow", alpha(C.shadow, 0), shade, "fan", C.shadow, false));
    let rest = this.bodyRest;
    if (moving) rest = rest.map((p) => ({ ...p, tris: this.bodyMap(p.tris, pose) }));
    return [rest[0], ...parts, ...rest.slice(1)];
  }

  // -- the head

  staticParts() {
    const c = this.c;
    const cx = c.size / 2;
    const hw = c.head_width / 2;
    const hh = c.head_height / 2;
    const headCy = this.chinY - hh;
    const back = [];
    const hairBack = ellipse(cx, headCy - 0.06 * hh, hw * 1.13, hh * 1.02, 36).map(([x, y]) => [x, Math.min(y, c.eye_y + 0.25 * (c.mouth_y - c.eye_y))]);
    back.push(ofFan("hair_back", C.hair_shade, hairBack));
    const earY = c.eye_y + 0.3 * (c.mouth_y - c.eye_y);
    const earH = 0.42 * (c.mouth_y - c.eye_y);
    for (const sx of [-1, 1]) {
      const ex = cx + sx * hw * 0.98;
      back.push(ofFan("ear", C.ear, ellipse(ex, earY, hw * 0.13, earH / 2, 14), C.skin_shade));
      back.push(ofFan("ear", alpha(C.skin_shade, 0), ellipse(ex + sx * hw * 0.02, earY, hw * 0.06, earH * 0.3, 10), [190, 130, 100, 170]));
    }

    const front = [];
    const fringeY = c.eye_y - c.brow_gap - 52;
    const templeY = c.eye_y - 0.9 * c.brow_gap;
    const m = 25;
    const outer = linspace(Math.PI + 0.2, -0.2, m).map((a) => [cx + hw * 1.07 * Math.cos(a), Math.min(headCy - 0.02 * hh - hh * 1.06 * Math.sin(a), templeY)]);
    const inner = smoothCurve(
      [
        [cx - hw * 1.02, templeY + 2],
        [cx - hw * 0.86, fringeY + 8],
        [cx - hw * 0.45, fringeY + 2],
        [cx - hw * 0.12, fringeY - 16],
        [cx + hw * 0.3, fringeY + 4],
        [cx + hw * 0.8, fringeY + 2],
        [cx + hw * 1.02, templeY + 2],
      ],
      m,
    );
    front.push(ofStrip("hair", C.hair, outer, inner, C.hair_shine));
    const sa = linspace(Math.PI * 0.72, Math.PI * 0.45, 12);
    const widths = linspace(0, Math.PI, 12).map((t) => 0.05 * hh * Math.sin(t));
    const shine = sa.map((a) => [cx + hw * 0.78 * Math.cos(a), headCy - hh * 0.93 * Math.sin(a)]);
    front.push(
      ofStrip(
        "hair_shine",
        alpha(C.hair_shine, 200),
        shine.map(([x, y], i) => [x, y - widths[i]]),
        shine.map(([x, y], i) => [x, y + widths[i]]),
      ),
    );
    const ey = c.eye_y;
    const nose = smoothCurve(
      [
        [cx - 3, ey + 8],
        [cx - 10, ey + 50],
        [cx - 20, ey + 78],
        [cx - 8, ey + 88],
        [cx + 8, ey + 88],
        [cx + 20, ey + 78],
        [cx + 10, ey + 50],
        [cx + 3, ey + 8],
      ],
      20,
    );
    front.push(ofFan("nose", alpha(C.nose, 0), nose, C.nose));
    const side = smoothCurve(
      [
        [cx + 2, ey + 24],
        [cx + 10, ey + 60],
        [cx + 17, ey + 84],
      ],
      10,
    );
    front.push(part("nose_shade", alpha(C.skin_shade, 110), strip(side, shifted(side, [9, 0])), "strip", alpha(C.skin_shade, 0), false));
    front.push(ofFan("nose", [240, 196, 160, 0], ellipse(cx, ey + 80, 12, 8, 12), [252, 218, 186, 160]));
    for (const sx of [-1, 1]) front.push(ofFan("nostril", C.lip_line, ellipse(cx + sx * 8, ey + 84, 4.5, 2.6, 8)));
    return [back, front];
  }

  /** The face's outline: the skull's ellipse above the jaw's hinges, the jaw moved by `drop`. */
  faceOutline(drop) {
    const c = this.c;
    const cx = c.size / 2;
    const hw = c.head_width / 2;
    const hh = c.head_height / 2;
    const headCy = this.chinY - hh;
    const jawTop = c.mouth_y - 30;
    const jw = c.jaw_width / 2;
    const yh = Math.min(jawTop, headCy + 0.95 * hh);
    const th = Math.asin(clip((yh - headCy) / hh, -1, 1));
    const skull = linspace(Math.PI - th, 2 * Math.PI + th, 30).map((a) => [cx + hw * Math.cos(a), headCy + hh * Math.sin(a)]);
    const hingeR = skull[skull.length - 1];
    const hingeL = skull[0];
    const corner = 0.62;
    const chinY = this.chinY;
    const pts = [
      hingeR,
      [cx + jw * 0.98, jawTop + (chinY - jawTop) * 0.45],
      [cx + jw * corner, chinY - 0.1 * (chinY - jawTop)],
      [cx, chinY],
      [cx - jw * corner, chinY - 0.1 * (chinY - jawTop)],
      [cx - jw * 0.98, jawTop + (chinY - jawTop) * 0.45],
      hingeL,
    ];
    const weight = [0, 0.35, 0.8, 1, 0.8, 0.35, 0];
    const jaw = smoothCurve(
      pts.map((q, i) => [q[0] + weight[i] * drop[0], q[1] + weight[i] * drop[1]]),
      20,
    );
    return [...skull.slice(0, -1), ...jaw.slice(0, -1)];
  }

  /** The mouth for marker positions p: the lips, and the inside when open. */
  mouthParts(p, isOpen) {
    const c = this.c;
    const t = c.lip_thickness / 2;
    const L = p[10];
    const R = p[11];
    const topOuter = through(L, add(p[12], [0, -t]), R, 14);
    const botOuter = through(L, add(p[13], [0, t]), R, 14);
    const parts = [];
    let topInner;
    let botInner;
    let meet = null;
    if (isOpen) {
      topInner = through(L, add(p[12], [0, t]), R, 14);
      botInner = through(L, add(p[13], [0, -t]), R, 14).map((b, i) => (b[1] - topInner[i][1] < 0 ? topInner[i] : b));
      const opening = [...topInner, ...botInner.slice().reverse().slice(1, -1)];
      parts.push(ofFan("mouth", C.mouth_interior, opening, C.mouth_deep));
      const depth = botInner.map((b, i) => b[1] - topInner[i][1]);
      const mid = [(botInner[7][0] + topInner[7][0]) / 2, (botInner[7][1] + topInner[7][1]) / 2];
      const tw = 0.36 * Math.hypot(R[0] - L[0], R[1] - L[1]);
      const th = 0.42 * Math.max(...depth);
      const bx = botInner.map((q) => q[0]);
      const by = botInner.map((q) => q[1]);
      const tongue = ellipse(mid[0], botInner[7][1] - 0.2 * th, tw, th, 18).map(([x, y]) => [x, Math.min(y, interp(x, bx, by) + 2)]);
      parts.push(ofFan("tongue", C.tongue, tongue, C.tongue_lit));
      const teethH = depth.map((d) => Math.min(d * 0.7, c.lip_thickness * 0.75));
      const gum = topInner.slice(2, -2).map((q) => [q[0], q[1] - 1]);
      const edge = topInner.slice(2, -2).map((q, i) => [q[0], q[1] + teethH[i + 2]]);
      for (const [a, b, u] of segments(gum, edge, 6, 0.07)) {
        const side = Math.abs(2 * u - 1) ** 1.5;
        parts.push(ofStrip("teeth", mix(C.teeth_shade, C.tooth_dark, side), a, b, mix(C.teeth, C.teeth_shade, side)));
      }
    } else {
      meet = through(L, [(p[12][0] + p[13][0]) / 2, (p[12][1] + p[13][1]) / 2], R, 14);
      topInner = botInner = meet;
    }
    parts.push(ofStrip("lip_top", C.lip_top, topOuter, topInner, C.lip));
    parts.push(ofStrip("lip_bottom", C.lip, botInner, botOuter, C.lip_lit));
    if (meet) {
      const half = linspace(0, Math.PI, 14).map((s) => 0.5 + 1.1 * Math.sin(s));
      parts.push(
        ofStrip(
          "mouth_line",
          C.lip_line,
          meet.map((q, i) => [q[0], q[1] - half[i]]),
          meet.map((q, i) => [q[0], q[1] + half[i]]),
        ),
      );
    }
    const m = [(p[13][0] + 0) * 0.8 + (0.2 * (L[0] + R[0])) / 2, (p[13][1] + 0.3 * t) * 0.8 + (0.2 * (L[1] + R[1])) / 2];
    parts.push(part("lip_shine", alpha(C.lip_shine, 0), fan(ellipse(m[0], m[1], 0.16 * (R[0] - L[0]), 0.3 * t, 10)), "fan", C.lip_shine, false));
    return parts;
  }

  /** One eye at (ex, ey): white, iris, pupil, glint, lids (CartoonFace._eye). */
  eye(ex, ey, look, raise, squint) {
    const c = this.c;
    const rx = c.eye_width / 2;
    const ry0 = c.eye_height / 2;
    const ry = ry0 * clip(1 + 0.3 * raise - 0.25 * Math.min(look.closure, 0), 0.6, 1.35);
    const lower = ey + ry * (1 - 0.45 * squint);
    const low = (q) => [q[0], Math.min(q[1], lower)];
    const parts = [ofFan("eye_white", C.eye_shade, ellipse(ex, ey, rx, ry, 20).map(low), C.eye_white)];
    const [yaw, pitch] = look.gaze;
    const k30 = 1 / Math.sin(Math.PI / 6);
    const gx = clip(rx * 0.62 * Math.sin((yaw * Math.PI) / 180) * k30, -0.55 * rx, 0.55 * rx);
    const gy = clip(ry0 * 0.55 * Math.sin((pitch * Math.PI) / 180) * k30, -0.5 * ry, 0.5 * ry);
    const ri = 0.62 * ry0;
    const ix = ex + gx;
    const iy = ey + 1 + gy;
    const inside = (q) => {
      const dx = q[0] - ex;
      const dy = q[1] - ey;
      const r = Math.hypot(dx / rx, dy / ry);
      const s = Math.min(1, 0.97 / Math.max(r, 1e-9));
      return low([ex + dx * s, ey + dy * s]);
    };
    const iris = ellipse(ix, iy, ri, ri, 16).map(inside);
    const pupil = ellipse(ix, iy, ri * 0.5, ri * 0.5, 12).map(inside);
    const glint = ellipse(ix - 0.32 * ri, iy - 0.36 * ri, 0.2 * ri, 0.2 * ri, 6).map(inside);
    parts.push(ofFan("iris", C.iris_deep, iris, C.iris), ofFan("pupil", C.pupil, pupil, C.pupil_dark), ofFan("glint", C.glint, glint));
    const closure = clip(look.closure, 0, 1);
    const lidY = ey - ry + closure * (lower - (ey - ry) + 1.5);
    const line = through([ex - rx - 1.5, ey], [ex, lidY], [ex + rx + 1.5, ey], LID_POINTS);
    if (closure > 0.02) {
      const lidTop = line.map(([x, y]) => {
        const u = clip((x - ex) / (rx + 2.5), -1, 1);
        return [x, Math.min(ey - (ry + 3) * Math.sqrt(1 - u * u), y)];
      });
      parts.push(ofStrip("lid", C.skin_shade, lidTop, line, C.skin));
    }
    const outer = ex > c.size / 2 ? 1 : -1;
    const thick = this.lashThick[outer];
    parts.push(
      ofStrip(
        "lash",
        C.lash,
        line.map(([x, y], i) => [x, y - 0.6 * thick[i]]),
        line.map(([x, y], i) => [x, y + 0.4 * thick[i]]),
      ),
    );
    const corner = outer > 0 ? line[line.length - 1] : line[0];
    const flick = [
      [corner[0], corner[1] - 1.5],
      [corner[0] + outer * 6, corner[1] - 4.5],
    ];
    parts.push(ofStrip("lash", C.lash, shifted(flick, [0, -1]), shifted(flick, [0, 1])));
    const lowLid = this.lowLid.map(([x, y]) => low([x * rx + ex, y * ry + ey]));
    parts.push(ofStrip("lid_line", [150, 100, 80, 110], lowLid, shifted(lowLid, [0, 1.2])));
    return parts;
  }

  /** The head's layers in conformation coordinates, back to front (CartoonFace.parts). */
  parts(params, now, eyes = null) {
    const c = this.c;
    const n = this.neutral;
    const p = this.positions(params);
    const cx = c.size / 2;
    const t = c.lip_thickness / 2;
    const sep = (p[13][1] - p[12][1] - (n[13][1] - n[12][1])) / this.maxima[13][1];
    this.lipSeparation = sep;
    const isOpen = this.mouth.update(sep);
    const drop = [p[13][0] - n[13][0], Math.max(p[13][1] - n[13][1], -0.5 * t)];
    const parts = [...this.back];
    const tris = fan(this.faceOutline(drop));
    const lit = [cx - 0.12 * c.head_width + 0.15 * drop[0], c.eye_y + 0.3 * (c.mouth_y - c.eye_y) + 0.15 * drop[1]];
    for (let i = 0; i < tris.length; i += 6) [tris[i], tris[i + 1]] = lit;
    parts.push(part("face", C.skin_shade, tris, "fan", C.skin_lit));
    for (const [corner, sx] of [
      [10, -1],
      [11, 1],
    ]) {
      const lift = Math.min(0, p[corner][1] - n[corner][1]) * 0.5;
      const blush = ellipse(cx + sx * (c.mouth_width / 2 + 0.12 * c.head_width), c.mouth_y - 40 + lift, 0.1 * c.head_width, 0.045 * c.head_height, 14);
      parts.push(part("cheek", C.cheek, fan(blush), "fan", C.cheek_glow, false));
    }
    const jw = c.jaw_width;
    const crease = through([cx - 0.11 * jw, 0], [cx, 4], [cx + 0.11 * jw, 0], 10).map(([x, y]) => [x + drop[0], y + p[13][1] + t + 0.35 * (this.chinY - c.mouth_y)]);
    const w = linspace(0, Math.PI, 10).map((s) => 1.6 * Math.sin(s));
    parts.push(
      ofStrip(
        "chin",
        C.chin,
        crease.map(([x, y], i) => [x, y - w[i]]),
        crease.map(([x, y], i) => [x, y + w[i]]),
      ),
    );
    parts.push(...this.front);
    parts.push(...this.mouthParts(p, isOpen));

    // Eyes: raised brows open them wider, a smile pushes the lower lid up; the lids and
    // irises follow the eyes block when the tracker measured the eyes, else they blink.
    const looks = (this.looks = this.eyes.update(eyes, now));
    const q = (i, d) => {
      const v = params[i] ? params[i][d] : 0;
      return Number.isNaN(v) ? 0 : v;
    };
    const sides = [
      [cx - c.eye_spacing / 2, [2, 3, 4], 10],
      [cx + c.eye_spacing / 2, [5, 6, 7], 11],
    ];
    sides.forEach(([ex, brow, corner], k) => {
      const raise = -(brow.reduce((s, i) => s + q(i, 1), 0) / 3);
      const squint = clip(-q(corner, 1), 0, 1);
      parts.push(...this.eye(ex, c.eye_y, looks[k], raise, squint));
    });

    const bt = c.brow_thickness;
    for (const [a, b, d] of [
      [2, 3, 4],
      [7, 6, 5],
    ]) {
      const mid = through(p[a], p[b], p[d], 12);
      const bw = linspace(0.35, 2.2, 12).map((s) => bt * (0.25 + 0.75 * Math.sin(s)));
      parts.push(
        ofStrip(
          "brow",
          C.brow,
          mid.map(([x, y], i) => [x, y - 0.55 * bw[i]]),
          mid.map(([x, y], i) => [x, y + 0.45 * bw[i]]),
        ),
      );
    }
    return parts;
  }
}
