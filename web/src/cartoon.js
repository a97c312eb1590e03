// The cartoon face in the browser: animation_client/faces/cartoon.py's layers, derived
// the same way from the same parameters, point for point. The face has its own
// conformation; its neutral marker positions give, through the face metrics of
// design.md, its own maxima, and parameters are applied as neutral + params * maxima,
// so one stream drives this face as it drives the Python client's.
// tests/test_web_face.py runs both on the same frames and compares every vertex, so
// the two cannot drift apart unnoticed.
//
// Coordinates are canvas pixels (x right, y down). A part is {name, colour, tris}
// with tris a flat array of triangles [x0, y0, x1, y1, x2, y2, ...].

import { HeadGeometry } from "./head.js";

export const COLOURS = {
  skin: [240, 196, 150],
  skin_shade: [226, 178, 132],
  hair: [90, 52, 30],
  hair_shade: [66, 38, 22],
  hair_shine: [124, 78, 46],
  ear: [232, 184, 140],
  neck: [214, 166, 124],
  shirt: [60, 96, 140],
  collar: [238, 238, 232],
  tongue: [200, 84, 96],
  cheek: [244, 170, 150],
  nose: [222, 170, 126],
  mouth_interior: [96, 18, 36],
  teeth: [252, 250, 236],
  lip: [204, 72, 84],
  lip_line: [140, 40, 52],
  eye_white: [250, 250, 250],
  pupil: [40, 70, 120],
  brow: [64, 36, 20],
  background: [200, 224, 236],
};
const C = COLOURS;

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

// ------------------------------------------------------------------ behaviour

/** Random blinks: intervals of min + Exponential(mean - min) seconds; `random` is injected. */
export class Blinker {
  constructor(random = Math.random, meanInterval = 7, minInterval = 1.5, closeS = 0.07, shutS = 0.08, openS = 0.12) {
    Object.assign(this, { random, meanInterval, minInterval, closeS, shutS, openS });
    this.next = null;
    this.blinks = 0;
  }
  after(t) {
    return t + this.minInterval - Math.log(1 - this.random()) * (this.meanInterval - this.minInterval);
  }
  closure(now) {
    let start = this.next === null ? this.after(now) : this.next;
    let dt = now - start;
    const total = this.closeS + this.shutS + this.openS;
    if (dt >= total) {
      this.blinks += 1;
      start = this.after(start + total);
      dt = now - start;
    }
    this.next = start;
    if (dt < 0) return 0;
    if (dt < this.closeS) return dt / this.closeS;
    if (dt < this.closeS + this.shutS) return 1;
    return Math.max(0, 1 - (dt - this.closeS - this.shutS) / this.openS);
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

// Depth above the head's dome per part, in dome heights; the body does not turn.
const DEPTH = { nose: 0.3, nostril: 0.3, hair_back: -0.1, ear: -0.05 };

// How far the stream's gaze moves the pupils: the whole eye width at these angles.
const GAZE_FULL = { yaw: 35, pitch: 25 };

// ------------------------------------------------------------------ the face

export class CartoonFace {
  constructor(conformation = CONFORMATION, { random = Math.random } = {}) {
    const c = (this.c = conformation);
    this.neutral = neutralOf(c);
    this.metrics = metricsOf(this.neutral);
    this.maxima = maximaOf(this.metrics).map(([h, v]) => [h * c.gain, v * c.gain]);
    this.blinker = new Blinker(random);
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
      return { name: p.name, colour: p.colour, tris: pts };
    });
    return [...this.body(pose), ...moved];
  }

  body(pose) {
    const c = this.c;
    const size = c.size;
    const cx = size / 2;
    const k = this.k;
    const chin = [cx * k + this.offset[0], this.chinY * k + this.offset[1]];
    const jw = (c.jaw_width / 2) * k;
    const neckW = 0.36 * jw;
    const shoulderY = chin[1] + 0.55 * (size - chin[1]);
    const parts = [];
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
      40,
    );
    parts.push({ name: "shoulders", colour: C.shirt, tris: strip(sh, sh.map(([x]) => [x, size + 4])) });
    const mouthY = c.mouth_y * k + this.offset[1];
    const topY = chin[1] - 0.3 * (chin[1] - mouthY);
    const top = [cx - neckW, topY, cx + neckW, topY];
    this.head.rigid(top, pose);
    const bot = [
      [cx - neckW * 1.12, shoulderY + 4],
      [cx + neckW * 1.12, shoulderY + 4],
    ];
    const left = [];
    const right = [];
    for (const t of linspace(0, 1, 8)) {
      const bend = Math.sin(Math.PI * t) * neckW * 0.08;
      left.push([top[0] + t * (bot[0][0] - top[0]) + bend, top[1] + t * (bot[0][1] - top[1])]);
      right.push([top[2] + t * (bot[1][0] - top[2]) - bend, top[3] + t * (bot[1][1] - top[3])]);
    }
    parts.push({ name: "neck", colour: C.neck, tris: strip(left, right) });
    const collar = [
      [bot[0][0] - neckW * 0.25, shoulderY + 2],
      [cx, shoulderY + neckW * 0.9],
      [bot[1][0] + neckW * 0.25, shoulderY + 2],
      [cx, shoulderY + neckW * 0.55],
    ];
    parts.push({ name: "collar", colour: C.collar, tris: fan(collar) });
    return parts;
  }

  staticParts() {
    const c = this.c;
    const cx = c.size / 2;
    const chinY = this.chinY;
    const hw = c.head_width / 2;
    const hh = c.head_height / 2;
    const headCy = chinY - hh;
    const back = [];
    const hairBack = ellipse(cx, headCy - 0.06 * hh, hw * 1.13, hh * 1.02, 48).map(([x, y]) => [x, Math.min(y, c.eye_y + 0.25 * (c.mouth_y - c.eye_y))]);
    back.push({ name: "hair_back", colour: C.hair_shade, tris: fan(hairBack) });
    const earY = c.eye_y + 0.3 * (c.mouth_y - c.eye_y);
    const earH = 0.42 * (c.mouth_y - c.eye_y);
    for (const sx of [-1, 1]) back.push({ name: "ear", colour: C.ear, tris: fan(ellipse(cx + sx * hw * 0.98, earY, hw * 0.13, earH / 2, 20)) });
    const jawTop = c.mouth_y - 30;
    const head = ellipse(cx, headCy, hw, hh, 48).map(([x, y]) => [x, Math.min(y, jawTop + 40)]);
    back.push({ name: "face", colour: C.skin, tris: fan(head) });

    const front = [];
    const fringeY = c.eye_y - c.brow_gap - 52;
    const templeY = c.eye_y - 0.9 * c.brow_gap;
    const m = 33;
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
    front.push({ name: "hair", colour: C.hair, tris: strip(outer, inner) });
    const sa = linspace(Math.PI * 0.72, Math.PI * 0.45, 12);
    const widths = linspace(0, Math.PI, 12).map((t) => 0.05 * hh * Math.sin(t));
    const shine = sa.map((a) => [cx + hw * 0.78 * Math.cos(a), headCy - hh * 0.93 * Math.sin(a)]);
    front.push({
      name: "hair_shine",
      colour: C.hair_shine,
      tris: strip(
        shine.map(([x, y], i) => [x, y - widths[i]]),
        shine.map(([x, y], i) => [x, y + widths[i]]),
      ),
    });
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
      28,
    );
    front.push({ name: "nose", colour: C.nose, tris: fan(nose) });
    for (const sx of [-1, 1]) front.push({ name: "nostril", colour: C.lip_line, tris: fan(ellipse(cx + sx * 8, ey + 82, 4, 2.5, 12)) });
    return [back, front];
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
    const chinY = this.chinY;
    const parts = [...this.back];
    const jawTop = c.mouth_y - 30;

    const jw = c.jaw_width / 2;
    const jaw = [[cx - jw, jawTop - 40]];
    for (const a of linspace(Math.PI, 0, 25)) {
      const w = Math.sin(a) ** 2;
      jaw.push([cx + jw * Math.cos(a) + w * drop[0], jawTop + (chinY - jawTop) * Math.sin(a) + w * drop[1]]);
    }
    jaw.push([cx + jw, jawTop - 40]);
    parts.push({ name: "jaw", colour: C.skin, tris: fan(jaw) });
    parts.push({ name: "chin", colour: C.skin_shade, tris: fan(ellipse(cx, chinY - 22, c.jaw_width * 0.12, 9, 20).map((q) => add(q, drop))) });
    for (const [corner, sx] of [[10, -1], [11, 1]]) {
      const lift = Math.min(0, p[corner][1] - n[corner][1]) * 0.5;
      parts.push({
        name: "cheek",
        colour: C.cheek,
        tris: fan(ellipse(cx + sx * (c.mouth_width / 2 + 0.12 * c.head_width), c.mouth_y - 38 + lift, 0.09 * c.head_width, 0.035 * c.head_height, 20)),
      });
    }
    parts.push(...this.front);

    const L = p[10];
    const R = p[11];
    const topOuter = through(L, add(p[12], [0, -t]), R);
    const botOuter = through(L, add(p[13], [0, t]), R);
    let topInner;
    let botInner;
    if (isOpen) {
      topInner = through(L, add(p[12], [0, t]), R);
      botInner = through(L, add(p[13], [0, -t]), R).map((b, i) => (b[1] - topInner[i][1] < 0 ? topInner[i] : b));
      parts.push({ name: "mouth", colour: C.mouth_interior, tris: strip(topInner, botInner) });
      const teethBot = topInner.map((q, i) => [q[0], q[1] + Math.min(botInner[i][1] - q[1], c.lip_thickness * 0.7)]);
      const tongueTop = botInner.map((b, i) => {
        const depth = b[1] - topInner[i][1];
        return [Math.max(b[0], teethBot[i][0]), Math.max(b[1] - 0.45 * depth, teethBot[i][1])];
      });
      parts.push({ name: "tongue", colour: C.tongue, tris: strip(tongueTop.slice(3, -3), botInner.slice(3, -3)) });
      parts.push({ name: "teeth", colour: C.teeth, tris: strip(topInner.slice(2, -2), teethBot.slice(2, -2)) });
    } else {
      const meet = through(L, [(p[12][0] + p[13][0]) / 2, (p[12][1] + p[13][1]) / 2], R);
      topInner = botInner = meet;
      parts.push({ name: "mouth_line", colour: C.lip_line, tris: strip(meet.map((q) => add(q, [0, -1.5])), meet.map((q) => add(q, [0, 1.5]))) });
    }
    parts.push({ name: "lip_top", colour: C.lip, tris: strip(topOuter, topInner) });
    parts.push({ name: "lip_bottom", colour: C.lip, tris: strip(botInner, botOuter) });

    // Eyes: whites, pupils, lids. Raised brows open them wider, a smile pushes the lower
    // lid up; the lids close with the eyes block's openness when the tracker measured
    // that eye, with the automatic blink otherwise; pupils follow its gaze.
    const blink = this.blinker.closure(now);
    const q = (i, d) => {
      const v = params[i] ? params[i][d] : 0;
      return Number.isNaN(v) ? 0 : v;
    };
    const sides = [
      [cx - c.eye_spacing / 2, [2, 3, 4], 10, eyes ? eyes.right : null],
      [cx + c.eye_spacing / 2, [5, 6, 7], 11, eyes ? eyes.left : null],
    ];
    for (const [ex, brow, corner, eye] of sides) {
      const rx = c.eye_width / 2;
      const ry0 = c.eye_height / 2;
      const raise = -(brow.reduce((s, i) => s + q(i, 1), 0) / 3);
      const ry = ry0 * Math.min(Math.max(1 + 0.3 * raise, 0.6), 1.3);
      const lower = c.eye_y + ry * (1 - 0.45 * Math.min(Math.max(-q(corner, 1), 0), 1));
      const white = ellipse(ex, c.eye_y, rx, ry, 28).map(([x, y]) => [x, Math.min(y, lower)]);
      parts.push({ name: "eye_white", colour: C.eye_white, tris: fan(white) });
      let gx = 0;
      let gy = 0;
      if (eye && eye.gaze) {
        gx = Math.max(-1, Math.min(1, eye.gaze[0] / GAZE_FULL.yaw)) * (rx - ry0 * 0.55);
        gy = Math.max(-1, Math.min(1, eye.gaze[1] / GAZE_FULL.pitch)) * (ry - Math.min(ry0, ry) * 0.55) * 0.5;
      }
      const pupil = ellipse(ex + gx, c.eye_y + 2 + gy, ry0 * 0.55, Math.min(ry0, ry) * 0.55, 20).map(([x, y]) => [x, Math.min(y, lower)]);
      parts.push({ name: "pupil", colour: C.pupil, tris: fan(pupil) });
      const closure = eye ? 1 - eye.openness : blink;
      if (closure > 0) {
        const lid = ellipse(ex, c.eye_y, rx + 1.5, ry + 1.5, 28).map(([x, y]) => [x, Math.min(y, c.eye_y - ry - 1.5 + closure * (2 * ry + 3))]);
        parts.push({ name: "lid", colour: C.skin_shade, tris: fan(lid) });
      }
    }

    const bt = c.brow_thickness;
    for (const [a, b, d] of [[2, 3, 4], [7, 6, 5]]) {
      const mid = through(p[a], p[b], p[d], 16);
      const w = linspace(0.35, 2.2, 16).map((s) => bt * (0.25 + 0.75 * Math.sin(s)));
      parts.push({
        name: "brow",
        colour: C.brow,
        tris: strip(mid.map(([x, y], i) => [x, y - 0.55 * w[i]]), mid.map(([x, y], i) => [x, y + 0.45 * w[i]])),
      });
    }
    return parts;
  }
}
