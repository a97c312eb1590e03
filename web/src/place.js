// One performer on the page: its receiver, calibration, jitter buffer, head motion and
// cartoon, and the canvas it is drawn on; as the Python client's Player and Decoder
// (animation_client/playback/), one per performer, so one performer's loss or
// re-calibration never touches another's.
//
// Every refusal is counted by its reason and the newest is shown on the page beside
// the face (`notice`), so a wrong key, a cut packet or a replayed frame is visible
// while the face goes on playing what was good (held, then eased to neutral).

import { CartoonFace, PRESETS } from "./cartoon.js";
import { drawIndicator, drawParts } from "./draw.js";
import { ProtocolError } from "./errors.js";
import { HeadMotion } from "./head.js";
import { decode, EPOCH_MOD, frameParams } from "./packets.js";
import { markerRows, Playback, poseRows } from "./playback.js";
import { FrameReceiver, sameId } from "./receiver.js";

const MAX_PENDING = 90;
const EYES_KEPT = 128;

export const wallMs = () => performance.timeOrigin + performance.now();

export class Place {
  constructor(name, { psk = null, receiver = null, preset = "standard", random = Math.random, canvas = null, onNotice = () => {} } = {}) {
    this.name = name;
    this.receiver = receiver ?? new FrameReceiver(psk);
    this.playback = new Playback();
    this.face = new CartoonFace(PRESETS[preset] ?? PRESETS.standard, { random });
    this.motion = new HeadMotion();
    this.canvas = canvas;
    this.onNotice = onNotice;
    this.pending = [];
    this.liveSession = null;
    this.eyes = new Map();
    this.applied = 0;
    this.calibrations = 0;
    this.dropped = {};
    this.notice = "";
    this.drawn = []; // [index, capture us, drawn wall ms] of each frame's first display
    this.highestDrawn = -1;
    this.capture = new Map(); // index -> capture us, while waiting to be drawn
    this.lastParts = null;
    this.lastState = "waiting";
    this.measure = false;
  }

  refuse(reason, message) {
    this.dropped[reason] = (this.dropped[reason] ?? 0) + 1;
    this.notice = message; // shown under the face, beside its name
    this.onNotice(this, reason, message);
  }

  startSession(sessionId, key, firstIndex) {
    this.liveSession = sessionId; // its calibrations are of this session id only
    this.receiver.setSession(sessionId, { key, firstIndex });
    if (this.receiver.calibration && !sameId(this.receiver.calibration.sessionId, sessionId)) this.receiver.calibration = null;
    this.pending = [];
  }

  /** A calibration packet's bytes (from the session or a proved room message). */
  calibration(data, now) {
    let cal;
    try {
      cal = decode(data);
    } catch (e) {
      if (!(e instanceof ProtocolError)) throw e;
      return this.refuse(e.reason, `calibration refused: ${e.message}`);
    }
    if (cal.type !== "calibration") return this.refuse("not_calibration", `expected a calibration, got ${cal.type}`);
    if (this.liveSession && !sameId(cal.sessionId, this.liveSession)) {
      return this.refuse("foreign_calibration", "calibration refused: it is of another session than the daemon's");
    }
    this.receiver.setCalibration(cal);
    this.calibrations += 1;
    const epoch = cal.epoch % EPOCH_MOD;
    for (const [acc, arrival] of this.pending) {
      if (acc.packet.epoch === epoch) this.apply(acc, arrival, cal);
      else this.dropped.epoch = (this.dropped.epoch ?? 0) + 1;
    }
    this.pending = [];
  }

  /** A frame packet's bytes that arrived at `now` (page seconds). */
  frame(data, now) {
    let acc;
    try {
      acc = this.receiver.receive(data);
    } catch (e) {
      if (!(e instanceof ProtocolError)) throw e;
      return this.refuse(e.reason, `frame refused: ${e.message}`);
    }
    const cal = this.receiver.calibration;
    if (!acc.calibrated || !cal) {
      if (this.pending.length >= MAX_PENDING) this.pending.shift();
      this.pending.push([acc, now]);
      return;
    }
    this.apply(acc, now, cal);
  }

  apply(acc, arrival, cal) {
    const pk = acc.packet;
    let pose = null;
    const hp = pk.headPose;
    if (hp && !pk.poseUnsure) {
      // Shifts in the performer's face widths, so each face moves in proportion; an unsure
      // pose is not followed: the last sure one is held.
      const fw = cal.metrics.face_width;
      pose = [
        [hp.roll, hp.scale - 1],
        [hp.x / fw, hp.y / fw],
        [hp.yaw, hp.pitch],
      ];
    }
    this.playback.push(acc.index, acc.t_us, frameParams(pk), arrival, pose);
    if (pk.eyes) {
      this.eyes.set(acc.index, pk.eyes);
      if (this.eyes.size > EYES_KEPT) this.eyes.delete(this.eyes.keys().next().value);
    }
    this.capture.set(acc.index, acc.t_us);
    if (this.capture.size > 1024) this.capture.delete(this.capture.keys().next().value);
    this.applied += 1;
  }

  /** The eyes of the frame shown (or the newest before it), null without an eyes block. */
  eyesAt(index) {
    if (index === null) return null;
    for (let i = index; i > index - 8; i--) {
      const e = this.eyes.get(i);
      if (e) return e;
    }
    return null;
  }

  /** Sample the stream for `now` and draw the face; returns the parts drawn. */
  draw(now, ctx, scale = 1) {
    const s = this.playback.sample(now);
    const pose = this.motion.update(poseRows(s.params), now);
    const parts = this.face.frame(markerRows(s.params), now, pose, this.eyesAt(s.index));
    const size = this.face.c.size;
    drawParts(ctx, parts, size, scale);
    drawIndicator(ctx, size, s.state);
    this.lastParts = parts;
    this.lastState = s.state;
    this.lastSample = s;
    if (s.index !== null && s.index > this.highestDrawn) {
      if (this.measure) ctx.getImageData(0, 0, 1, 1); // the frame is really drawn (bench_e2e's read back)
      const wall = wallMs();
      for (const [i, t] of this.capture) {
        if (i > s.index) continue;
        this.drawn.push([i, t, wall]);
        this.capture.delete(i);
      }
      if (this.drawn.length > 20000) this.drawn.splice(0, 10000);
      this.highestDrawn = s.index;
    }
    return parts;
  }
}
