// Head motion of the face, as animation_client/faces/head.py: the stream's head pose,
// soft-limited and low-passed (HeadMotion), and the 2.5-D map of the head's points
// (HeadGeometry.apply): a relief over the head ellipse, whose front turns as one piece,
// makes a yaw or pitch a 2.5-D turn, then roll and scale about the pivot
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

// The relief (head radii from the ellipse's centre): the face's front turns as one piece
// up to PLATEAU either side of the middle (a tilt: SIDES), from the crown (CROWN above
// the centre) down past the chin (CHIN below it), falling to nothing at the sides, the
// top of the ellipse and NECK radii below its centre; below the chin it narrows to the neck.
const PLATEAU = 0.3;
const SIDES = 0.55;
const CROWN = 0.55;
const CHIN = 0.6;
const NECK = 1.6;
const NARROW = [0.75, 1.15];
const NECK_WIDTH = 0.6;
const SLOPE_YAW = Math.PI / 2 / (1 - PLATEAU);
const SLOPE_PITCH = Math.PI / 2 / (1 - CROWN);

/** 1 up to t0, falling as cos^2 to 0 at t1 (no slope at either end), 0 beyond. */
function fall(t, t0, t1) {
  const u = Math.min(Math.max((t - t0) / (t1 - t0), 0), 1);
  const c = Math.cos(0.5 * Math.PI * u);
  return c * c;
}

export class HeadGeometry {
  constructor(centre, radii, pivot, faceWidth, depth = 0.55, sway = 0.15) {
    Object.assign(this, { centre, radii, pivot, faceWidth, depth, sway });
  }

  scaled(sx, sy) {
    const [c, r, v] = [this.centre, this.radii, this.pivot];
    return new HeadGeometry([c[0] * sx, c[1] * sy], [r[0] * sx, r[1] * sy], [v[0] * sx, v[1] * sy], this.faceWidth * sx, this.depth, this.sway);
  }

  /** [zYaw, zPitch] at (x, y): how far the point stands out for a turn and for a tilt. */
  relief(x, y) {
    const a = Math.abs(x - this.centre[0]) / this.radii[0];
    const b = (y - this.centre[1]) / this.radii[1];
    const v = b < 0 ? fall(-b, CROWN, 1) : fall(b, CHIN, NECK);
    let u = Math.min(Math.max((b - NARROW[0]) / (NARROW[1] - NARROW[0]), 0), 1);
    u = u * u * (3 - 2 * u);
    const w = 1 - (1 - NECK_WIDTH) * u;
    return [fall(a / w, PLATEAU * (1 - u), 1) * v, fall(a / w, SIDES, 1) * v];
  }

  /** Moves the flat points `pts` ([x0, y0, x1, y1, ...]) in place; `extra` per point or a number. */
  apply(pts, pose, extra = 0) {
    if (isNeutral(pose)) return pts;
    const n = pts.length / 2;
    if (pose.yaw || pose.pitch) {
      let yaw = (pose.yaw * Math.PI) / 180;
      let pitch = (pose.pitch * Math.PI) / 180;
      let sy = Math.sin(yaw);
      let sp = Math.sin(pitch);
      // The Jacobian determinant stays above MIN_DET: a turn and a tilt together are scaled back.
      const m = this.depth * Math.hypot(SLOPE_YAW * sy, SLOPE_PITCH * sp);
      if (m > 1 - MIN_DET) {
        const k = (1 - MIN_DET) / m;
        sy *= k;
        sp *= k;
        yaw = Math.asin(sy);
        pitch = Math.asin(sp);
      }
      const [rx, ry] = this.radii;
      const [cx, cy] = this.centre;
      const cyaw = Math.cos(yaw) - 1;
      const cpitch = Math.cos(pitch) - 1;
      for (let i = 0; i < n; i++) {
        const e = typeof extra === "number" ? extra : extra[i];
        const x = pts[2 * i];
        const y = pts[2 * i + 1];
        const [zy, zp] = this.relief(x, y);
        pts[2 * i] = x + rx * sy * ((zy + e) * this.depth + this.sway) + (x - cx) * cyaw * zy;
        pts[2 * i + 1] = y + ry * sp * ((zp + e) * this.depth + this.sway) + (y - cy) * cpitch * zp;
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

  /** Roll, scale and shift only (parts attached to the skull). */
  rigid(pts, pose) {
    return this.apply(pts, { ...pose, yaw: 0, pitch: 0 });
  }
}
