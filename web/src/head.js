// Head motion of the face, as animation_client/faces/head.py: the stream's head pose,
// soft-limited and low-passed (HeadMotion), and the 2.5-D map of the head's points
// (HeadGeometry.apply): a dome over the head ellipse makes a yaw or pitch a turn in
// which the middle of the face moves furthest, then roll and scale about the pivot
// under the jaw and the shift in face widths. The numbers are the Python client's,
// so one stream moves both faces alike (tests/test_web_face.py compares the vertices).

export const NEUTRAL_POSE = Object.freeze({ roll: 0, scale: 1, x: 0, y: 0, yaw: 0, pitch: 0 });

export const LIMITS = { roll: 30, yaw: 35, pitch: 20, scale: 0.12, x: 0.3, y: 0.2, pitchGain: 0.6, tauS: 0.12 };
const MIN_DET = 0.25;

function soft(v, limit) {
  return limit > 0 ? limit * Math.tanh(v / limit) : 0;
}

export function isNeutral(p) {
  return p.roll === 0 && p.scale === 1 && p.x === 0 && p.y === 0 && p.yaw === 0 && p.pitch === 0;
}

/** Pose from playback's rows [[roll, scale - 1], [x, y], [yaw, pitch]] (null: neutral). */
export function poseFromRows(rows) {
  if (!rows) return { ...NEUTRAL_POSE };
  const z = (v) => (Number.isNaN(v) ? 0 : v);
  return { roll: z(rows[0][0]), scale: 1 + z(rows[0][1]), x: z(rows[1][0]), y: z(rows[1][1]), yaw: z(rows[2][0]), pitch: z(rows[2][1]) };
}

export class HeadMotion {
  constructor(limits = LIMITS, enabled = true) {
    this.limits = limits;
    this.enabled = enabled;
    this.angles = null;
    this.last = null;
    this.pose = { ...NEUTRAL_POSE };
  }

  update(rows, now) {
    if (!this.enabled) return (this.pose = { ...NEUTRAL_POSE });
    const L = this.limits;
    const p = poseFromRows(rows);
    const target = [p.yaw, p.pitch * L.pitchGain];
    let angles;
    if (this.angles === null || this.last === null) angles = target;
    else if (now > this.last && L.tauS > 0) {
      const k = 1 - Math.exp(-(now - this.last) / L.tauS);
      angles = [this.angles[0] + k * (target[0] - this.angles[0]), this.angles[1] + k * (target[1] - this.angles[1])];
    } else if (now > this.last) angles = target;
    else angles = this.angles;
    this.angles = angles;
    this.last = now;
    this.pose = {
      roll: soft(p.roll, L.roll),
      scale: 1 + soft(p.scale - 1, L.scale),
      x: soft(p.x, L.x),
      y: soft(p.y, L.y),
      yaw: soft(angles[0], L.yaw),
      pitch: soft(angles[1], L.pitch),
    };
    return this.pose;
  }
}

export class HeadGeometry {
  constructor(centre, radii, pivot, faceWidth, depth = 0.85, sway = 0.15) {
    Object.assign(this, { centre, radii, pivot, faceWidth, depth, sway });
  }

  scaled(sx, sy) {
    const [c, r, v] = [this.centre, this.radii, this.pivot];
    return new HeadGeometry([c[0] * sx, c[1] * sy], [r[0] * sx, r[1] * sy], [v[0] * sx, v[1] * sy], this.faceWidth * sx, this.depth, this.sway);
  }

  dome(x, y) {
    const a = (x - this.centre[0]) / this.radii[0];
    const b = (y - this.centre[1]) / this.radii[1];
    return Math.min(Math.max(1 - a * a - b * b, 0), 1);
  }

  /** Moves the flat points `pts` ([x0, y0, x1, y1, ...]) in place; `extra` per point or a number. */
  apply(pts, pose, extra = 0) {
    if (isNeutral(pose)) return pts;
    const n = pts.length / 2;
    if (pose.yaw || pose.pitch) {
      let sy = Math.sin((pose.yaw * Math.PI) / 180);
      let sp = Math.sin((pose.pitch * Math.PI) / 180);
      const m = 2 * this.depth * Math.hypot(sy, sp);
      if (m > 1 - MIN_DET) {
        sy = (sy * (1 - MIN_DET)) / m;
        sp = (sp * (1 - MIN_DET)) / m;
      }
      const [rx, ry] = this.radii;
      for (let i = 0; i < n; i++) {
        const e = typeof extra === "number" ? extra : extra[i];
        const h = (this.dome(pts[2 * i], pts[2 * i + 1]) + e) * this.depth + this.sway;
        pts[2 * i] += rx * sy * h;
        pts[2 * i + 1] += ry * sp * h;
      }
    }
    const a = (pose.roll * Math.PI) / 180;
    const ca = Math.cos(a) * pose.scale;
    const sa = Math.sin(a) * pose.scale;
    const [px, py] = this.pivot;
    const fw = this.faceWidth;
    for (let i = 0; i < n; i++) {
      const dx = pts[2 * i] - px;
      const dy = pts[2 * i + 1] - py;
      pts[2 * i] = px + ca * dx - sa * dy + pose.x * fw;
      pts[2 * i + 1] = py + sa * dx + ca * dy + pose.y * fw;
    }
    return pts;
  }

  /** Roll, scale and shift only (parts attached to the skull, the neck's top). */
  rigid(pts, pose) {
    return this.apply(pts, { ...pose, yaw: 0, pitch: 0 });
  }
}
